"""A direct rasteriser of element fields on a triangle mesh, and the stress maps' colour rule as pixels.

The report's heat map used to be a matplotlib ``tripcolor`` saved with a
tight bounding box: two full draws of about 6,000 polygons and every label
(1.2 s of a 2.5 s report).  The picture is simple -- each pixel takes the
colour of the element under its centre -- so it is computed here with
numpy: each triangle crosses each row of pixel centres in one interval,
the pixels whose centres lie in it are filled (a pixel centre on an edge
shared by two triangles goes to the higher-numbered one, every run), so the
work is proportional to the rows and pixels covered.

The colour rule is the one of the GUI map and of
:func:`hipfrac_core.femur.heatmap.heatmap_figure`: the ``turbo`` colour map
on 0 .. ``vmax`` (:func:`hipfrac_core.femur.heatmap.color_limits`: the 99th
percentile of element stress), values above ``vmax`` in the top colour
(the colour bar's "extend max"), matplotlib's 256-entry lookup table.
"""
from __future__ import annotations

import numpy as np

__all__ = ["element_index_image", "colour_rule_rgb", "field_image", "CMAP_NAME", "PNG_COMPRESS_LEVEL"]

#: zlib level of the report's PNGs: 3 encodes the four figures in half the time of 6 (22 vs 44 ms, demo
#: patient) for 3 % more bytes; the PDF holds the pixels re-compressed by reportlab, the same either way.
PNG_COMPRESS_LEVEL = 3

#: The colour map of every stress map (GUI and report).
CMAP_NAME = "turbo"

#: matplotlib's ``turbo`` lookup table as it draws it (``(lut * 255).astype(uint8)``, 256 RGB
#: entries, hex): the colour map of Mikhailov, "Turbo, an improved rainbow colormap for
#: visualization" (Google AI blog, 2019; Apache-2.0), kept here so that the report does not
#: import matplotlib (about 0.3 s of CPU) for one table; tests/report check it against matplotlib's.
_TURBO_HEX = (
    "30123b31154232184a341b51351e5836215f37236538266c3929723a2c793b2f7f3c32853c358b3d37913e3a963f3d9c"
    "4040a14043a64145ab4148b0424bb5434eba4350be4353c24456c74458cb455bce455ed24560d64563d94666dd4668e0"
    "466be3466de64670e84673eb4675ed4678f0467af2467df4467ff64682f84584f94587fb4589fc448cfd438efd4291fe"
    "4193fe4096fe3f98fe3e9bfe3c9dfd3ba0fc39a2fc38a5fb36a8f934aaf833acf631aff52fb1f32db4f12bb6ef2ab9ed"
    "28bbeb26bde925c0e623c2e421c4e120c6df1ec9dc1dcbda1ccdd71bcfd41ad1d219d3cf18d5cc18d7ca17d9c717dac4"
    "17dcc217debf18e0bd18e1ba19e3b81ae4b61be5b41de7b11ee8af20e9ac22eba924eca627eda329eea02cef9d2ff09a"
    "32f19735f39438f4913bf48d3ff58a42f68746f7834af8804df97c51f97955fa7659fb725dfb6f61fc6c65fc6869fd65"
    "6dfd6271fd5f74fe5c78fe597cfe5680fe5384fe5087fe4d8bfe4b8efe4892fe4695fe4498fe429bfd409efd3ea1fc3d"
    "a4fc3ba6fb3aa9fb39acfa37aef937b1f836b3f835b6f735b9f534bbf434bef334c0f233c3f133c5ef33c8ee33caed33"
    "cdeb34cfea34d1e834d4e735d6e535d8e335dae236dde036dfde36e1dc37e3da37e5d838e7d738e8d538ead339ecd139"
    "edcf39efcd39f0cb3af2c83af3c63af4c43af6c23af7c039f8be39f9bc39f9ba38fab737fbb537fbb336fcb035fcae34"
    "fdab33fda932fda631fda330fea12ffe9e2efe9b2dfe982cfd952bfd9229fd8f28fd8c27fc8926fc8624fb8323fb8022"
    "fa7d20fa7a1ff9771ef8741cf7711bf76e1af66b18f56817f46516f36315f26014f15d13ef5a11ee5810ed550fec520e"
    "ea500de94d0de84b0ce6490be5460ae3440ae24209e04008de3e08dd3c07db3a07d93806d73606d63405d43205d23005"
    "d02f04ce2d04cb2b03c92903c72803c52602c32402c02302be2102bb1f01b91e01b61c01b41b01b11901ae1801ac1601"
    "a91501a61401a31201a011019d10019a0e01970d01940c01910b018e0a018b09018708018407018106027d05027a0402"
)

#: Triangle rows handled per chunk (bounds the temporaries of one step to a few tens of MB).
_CHUNK_SPANS = 400_000


def element_index_image(nodes_px: np.ndarray, triangles: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Index of the triangle under each pixel centre of an image ``shape`` (rows, cols); -1 outside the mesh.

    Parameters
    ----------
    nodes_px : (n, 2) float ndarray
        Node positions in pixels, (column, row); pixel ``(r, c)`` covers
        ``[c, c+1) x [r, r+1)`` and its centre is ``(c + 0.5, r + 0.5)``.
    triangles : (m, 3) int ndarray
        Node indices of each triangle (either orientation).
    shape : (rows, cols)

    Returns
    -------
    (rows, cols) int32 ndarray
        A pixel whose centre lies inside triangle ``k`` (or on its edge) is
        ``k``; on an edge shared by two triangles, the higher index (up to
        rounding of the crossing, below 1e-9 px).
    """
    rows, cols = int(shape[0]), int(shape[1])
    out = np.full((rows, cols), -1, np.int32)
    p = np.asarray(nodes_px, float)[np.asarray(triangles, np.int64)]  # (m, 3, 2)
    if p.size == 0 or rows == 0 or cols == 0:
        return out
    # rows whose pixel centres y = r + 0.5 can cross each triangle
    r0 = np.clip(np.ceil(p[..., 1].min(axis=1) - 0.5), 0, rows).astype(np.int64)
    r1 = np.clip(np.floor(p[..., 1].max(axis=1) - 0.5) + 1, 0, rows).astype(np.int64)
    bh = np.maximum(r1 - r0, 0)
    live = np.nonzero(bh > 0)[0]
    if live.size == 0:
        return out
    # chunks in index order, so that on a shared edge the higher index is written last
    per = max(1, _CHUNK_SPANS // int(bh[live].max()))
    for s in range(0, live.size, per):
        k = live[s:s + per]
        _fill_spans(out, p[k], r0[k], bh[k], k)
    return out


def _fill_spans(out, p, r0, bh, index) -> None:
    """Write ``index`` into the pixels of ``out`` whose centres lie in the triangles ``p`` (one chunk).

    Each triangle meets the horizontal line through a row's pixel centres in
    one interval (it is convex): the smallest and the largest crossing of its
    three edges.  The pixels whose centres fall in that interval are a span.
    """
    rows, cols = out.shape
    dr = np.arange(int(bh.max()))
    rr = r0[:, None] + dr[None, :]  # (k, R) rows
    y = rr + 0.5
    lo = np.full(rr.shape, np.inf)
    hi = np.full(rr.shape, -np.inf)
    for i, j in ((0, 1), (1, 2), (2, 0)):
        xi, yi = p[:, i, 0][:, None], p[:, i, 1][:, None]
        ex, ey = (p[:, j, 0] - p[:, i, 0])[:, None], (p[:, j, 1] - p[:, i, 1])[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (y - yi) / ey
        hit = (t >= 0) & (t <= 1)  # a horizontal edge (ey == 0) never hits: its ends are the other edges'
        x = xi + np.where(hit, t, 0.0) * ex
        lo = np.where(hit, np.minimum(lo, x), lo)
        hi = np.where(hit, np.maximum(hi, x), hi)
    c0 = np.clip(np.ceil(lo - 0.5), 0, cols)
    c1 = np.clip(np.floor(hi - 0.5) + 1, 0, cols)
    ok = (dr[None, :] < bh[:, None]) & np.isfinite(lo) & (c1 > c0)
    t_idx, _ = np.nonzero(ok)
    c0, c1, rr = c0[ok].astype(np.int64), c1[ok].astype(np.int64), rr[ok]
    n = c1 - c0
    # expand the spans into pixels: span s covers columns c0[s] .. c1[s] - 1 of row rr[s]
    first = np.repeat(np.cumsum(n) - n, n)
    cc = np.repeat(c0, n) + (np.arange(int(n.sum())) - first)
    # numpy writes repeated indices in order, so the later (higher) triangle wins a shared pixel
    out[np.repeat(rr, n), cc] = index[np.repeat(t_idx, n)]


_TURBO = np.frombuffer(bytes.fromhex("".join(_TURBO_HEX)), np.uint8).reshape(256, 3)


def colour_rule_rgb(values, vmax: float) -> np.ndarray:
    """(..., 3) uint8 RGB of ``values`` under the stress maps' rule: ``turbo`` on 0..``vmax``, above in the top colour.

    Exactly what matplotlib draws for ``cmap="turbo", vmin=0, vmax=vmax``
    (its 256-entry table; a non-finite value is white here, where matplotlib
    leaves it transparent on white).
    """
    v = np.asarray(values, float)
    norm = v / max(float(vmax), 1e-12)
    # matplotlib's ListedColormap: entry floor(x * 256), x == 1 the last entry, below 0 the first
    # ("under"), at or above 1 the last ("over"; turbo sets neither, so they are the end colours)
    x = np.where(np.isfinite(norm), norm, 0.0) * _TURBO.shape[0]
    rgb = _TURBO.take(np.clip(x, 0, _TURBO.shape[0] - 1).astype(np.int64), axis=0)  # a new array
    rgb[~np.isfinite(norm)] = 255
    return rgb


def field_image(nodes_px, triangles, element_values, shape, vmax: float,
                background=(255, 255, 255)) -> tuple[np.ndarray, np.ndarray]:
    """RGB image of an element field and the index image it came from (:func:`element_index_image`).

    Pixels outside the mesh are ``background``.
    """
    idx = element_index_image(nodes_px, triangles, shape)
    colours = colour_rule_rgb(np.asarray(element_values, float), vmax)  # one colour per element
    rgb = np.empty((*idx.shape, 3), np.uint8)
    rgb[...] = background
    inside = idx >= 0
    rgb[inside] = colours[idx[inside]]
    return rgb, idx
