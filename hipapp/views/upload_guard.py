"""A file box that refuses a file over its size limit in the browser, before a byte is sent.

Bokeh's ``FileInput`` reads a chosen file in the browser and sends it to the
server base64-encoded (4/3 of its size) in one websocket message.  A file
over the server's ``websocket_max_message_size`` (``hipapp.app``) then made
the server drop the connection: the page froze with nothing said.  A file
over the upload limit but under the message limit crossed the network only
to be refused.

:class:`UploadGuard` is a small script next to a ``FileInput`` (found by its
CSS class): in the capture phase of the file box's ``change`` event it
compares each file's size with the limit; a file over it is not read (the
event does not reach Bokeh's handler), the box is emptied, and only the
file's name and size go to the server (``refused``), where the view says
so in the words of every size message (:func:`hipapp.words.oversize_text`).
The script loads nothing (the GUI stays offline); the server's own check
(:func:`hipapp.words.checked_upload`) stays for a page without it.
"""
from __future__ import annotations

import param
from panel.reactive import ReactiveHTML

__all__ = ["UploadGuard"]

_ATTACH = """
const cls = data.target_class
const guard = (root) => {
  if (root == null || root.__hipapp_guard === cls) return
  root.__hipapp_guard = cls
  // capture phase, on the file box's shadow root: before Bokeh's handler on the <input> reads the file
  root.addEventListener('change', (ev) => {
    const input = ev.target
    if (input == null || input.type !== 'file' || input.files == null) return
    for (const f of input.files) {
      if (f.size > data.limit) {
        ev.stopImmediatePropagation()
        input.value = ''
        state.count = (state.count || 0) + 1
        data.refused = {name: f.name, size: f.size, count: state.count}
        return
      }
    }
  }, true)
}
const attach = () => {
  if (state.model == null) {
    for (const doc of Bokeh.documents) {
      for (const m of doc.all_models) {
        if (m.css_classes != null && m.css_classes.includes(cls) && m.constructor.__name__ === 'FileInput') state.model = m
      }
    }
  }
  if (state.model == null) return
  for (const v of Bokeh.index.find(state.model)) guard(v.shadow_el)  // a re-rendered box is guarded again
}
attach()
state.timer = setInterval(attach, 500)
"""


class UploadGuard(ReactiveHTML):
    """Refuses, in the browser, a file over ``limit`` bytes chosen in the FileInput of CSS class ``target_class``.

    ``refused`` is what the browser reports of such a file: ``{"name", "size", "count"}``
    (``count`` makes the same file chosen twice a new event).
    """

    target_class = param.String(doc="The CSS class of the guarded FileInput (one per page).")
    limit = param.Integer(default=0, bounds=(0, None), doc="Largest accepted file, bytes.")
    refused = param.Dict(default={}, doc="Name, size (bytes) and count of the last file refused in the browser.")

    _template = '<div id="upload_guard_el" style="display: none"></div>'

    _scripts = {
        "render": _ATTACH,
        "remove": "if (state.timer != null) clearInterval(state.timer)",
    }

    def __init__(self, **params):
        params.setdefault("width", 0)
        params.setdefault("height", 0)
        params.setdefault("margin", 0)
        params.setdefault("sizing_mode", "fixed")
        super().__init__(**params)
