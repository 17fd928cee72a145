"""Meshcat adapter: a fall trajectory in, a 3-D scene and its animation out.

Thin by design (the meshcat style): the core computes the trajectory
(``FallResult.joint_positions_m``, rows ankle, knee, hip, head top, hip
contact point, in the fall frame with z up and the ground at z = 0); this
module only draws it.  One drawing function, :func:`draw_pose`, places the
three links for one instant; it is called on a live
:class:`meshcat.Visualizer` (Jupyter, ``vis.open()``) and on every frame of a
recorded :class:`meshcat.animation.Animation`, so the live view and the
animation cannot disagree.

The GUI embeds :meth:`FallScene.static_html` (meshcat's ``static_html()``:
the viewer JavaScript ships inside the meshcat wheel, so it works offline)
as an ``<iframe srcdoc=...>``, with hipapp's own player (:func:`player_html`:
play, pause, replay and a time slider; meshcat's control panel is hidden);
the fall plays once when the page opens.

Servers: meshcat's ``static_html`` asks its zmq server for the scene, so one
server subprocess is started lazily and reused; :func:`shutdown` stops it
with ``vis.window.server_proc.kill()`` (``Visualizer.close()`` raises in
meshcat 0.3.2).
"""
from __future__ import annotations

import atexit
import threading
from dataclasses import dataclass

import numpy as np

__all__ = [
    "LINKS",
    "FallScene",
    "draw_pose",
    "build_scene",
    "record_animation",
    "link_transform",
    "get_visualizer",
    "shutdown",
    "srcdoc_iframe",
    "camera_pose",
    "grid_lines",
    "player_html",
]

#: (name, proximal joint row, distal joint row, radius m, colour) of the
#: three links of the model (thesis Figure 4.2).
LINKS = (
    ("shank", 0, 1, 0.045, 0x4C72B0),
    ("thigh", 1, 2, 0.065, 0x55A868),
    ("trunk", 2, 3, 0.12, 0xC44E52),
)
ROOT = "fall"
_ANKLE, _KNEE, _HIP, _HEAD, _CONTACT = range(5)


def link_transform(p0, p1) -> np.ndarray:
    """4x4 transform putting a meshcat cylinder (axis +y, centred) from p0 to p1.

    Parameters
    ----------
    p0, p1 : (3,) array, m

    Examples
    --------
    >>> T = link_transform([0, 0, 0], [0, 0, 2.0])
    >>> np.allclose(T[:3, 3], [0, 0, 1]), np.allclose(T[:3, :3] @ [0, 1, 0], [0, 0, 1])
    (True, True)
    """
    p0 = np.asarray(p0, float)
    p1 = np.asarray(p1, float)
    d = p1 - p0
    n = np.linalg.norm(d)
    u = d / n if n > 0 else np.array([0.0, 1.0, 0.0])
    y = np.array([0.0, 1.0, 0.0])
    v = np.cross(y, u)
    s = np.linalg.norm(v)
    c = float(np.dot(y, u))
    if s < 1e-12:  # parallel or antiparallel to +y
        R = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    else:  # Rodrigues' rotation of +y onto u
        k = v / s
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        R = np.eye(3) + s * K + (1 - c) * K @ K
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = (p0 + p1) / 2
    return T


def _translation(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = np.asarray(p, float)
    return T


def draw_pose(vis, joints_m) -> None:
    """Place the links and the hip contact point for one instant.

    ``vis`` is a meshcat ``Visualizer`` or an animation frame
    (``anim.at_frame(vis, i)``) -- both take ``[path]`` and
    ``set_transform``.  ``joints_m`` is (5, 3): ankle, knee, hip, head top,
    hip contact point, m.
    """
    j = np.asarray(joints_m, float)
    root = vis[ROOT]
    for name, a, b, _, _ in LINKS:
        root[name].set_transform(link_transform(j[a], j[b]))
    for name, row in (("knee", _KNEE), ("hip", _HIP)):
        root["joints"][name].set_transform(_translation(j[row]))
    root["hip_contact"].set_transform(_translation(j[_CONTACT]))


def _ground_extent(joints_m, margin_m=0.6):
    """(centre_xy, size_m) of a square ground under every pose of the trajectory."""
    J = np.asarray(joints_m, float).reshape(-1, 3)
    lo, hi = J[:, :2].min(axis=0), J[:, :2].max(axis=0)
    centre = (lo + hi) / 2
    size = float(max(hi - lo)) + 2 * margin_m
    return centre, max(2.0, float(np.ceil(size / GRID_STEP_M) * GRID_STEP_M))


#: Spacing of the ground grid lines, m.
GRID_STEP_M = 0.25


def grid_lines(centre_xy, size_m, step_m=GRID_STEP_M, z_m=0.001):
    """(3, 2k) end points of the ground grid's lines: on the ground plane, its edges included."""
    cx, cy = (float(v) for v in centre_xy)
    h = size_m / 2
    ticks = np.arange(-h, h + 1e-9, step_m)
    pts = []
    for u in ticks:
        pts += [[cx + u, cy - h, z_m], [cx + u, cy + h, z_m], [cx - h, cy + u, z_m], [cx + h, cy + u, z_m]]
    return np.asarray(pts, float).T


def build_scene(vis, joints0_m, *, impact_point_m=None, ground_size_m=None, trajectory_m=None) -> None:
    """Create the objects (ground with its grid, links, joints, contact point, impact marker).

    Link lengths are taken from the first pose (the links are rigid).  The
    ground is a square under the whole trajectory with its own grid drawn on
    it (meshcat's default grid and axes are hidden, so grid and plane agree).
    The impact marker is hidden until the impact frame of the animation.
    """
    import meshcat.geometry as g

    j = np.asarray(joints0_m, float)
    traj = j[None] if trajectory_m is None else np.asarray(trajectory_m, float)
    centre, size = _ground_extent(traj)
    if ground_size_m is not None:
        size = float(ground_size_m)
    vis[ROOT].delete()
    vis["/Grid"].set_property("visible", False)
    vis["/Axes"].set_property("visible", False)
    root = vis[ROOT]
    ground = root["ground"]
    ground.set_object(g.Box([size, size, 0.01]), g.MeshLambertMaterial(color=0xB0B0B0, opacity=0.9))
    ground.set_transform(_translation([centre[0], centre[1], -0.005]))
    root["grid"].set_object(g.LineSegments(g.PointsGeometry(grid_lines(centre, size)),
                                           g.LineBasicMaterial(color=0x707070)))
    for name, a, b, radius, colour in LINKS:
        length = float(np.linalg.norm(j[b] - j[a]))
        root[name].set_object(g.Cylinder(length, radius), g.MeshLambertMaterial(color=colour))
    for name in ("knee", "hip"):
        root["joints"][name].set_object(g.Sphere(0.06), g.MeshLambertMaterial(color=0x333333))
    root["hip_contact"].set_object(g.Sphere(0.035), g.MeshLambertMaterial(color=0xFFB000))
    if impact_point_m is not None:
        # Flat red disc on the ground where the hip lands; hidden until the
        # impact frame of the animation (a discrete "visible" track).
        marker = root["impact_marker"]
        marker.set_object(g.Cylinder(0.004, 0.12), g.MeshLambertMaterial(color=0xFF0000, opacity=0.8))
        p = np.array(impact_point_m, float)
        p[2] = 0.003
        T = _translation(p)
        T[:3, :3] = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)  # cylinder axis +y -> +z
        marker.set_transform(T)
        marker.set_property("visible", False)
    draw_pose(vis, j)


def record_animation(vis, t_s, joints_m, *, impact_index=None, fps_sim=200.0, slow_motion=4.0, hold_s=0.15):
    """Resample the trajectory uniformly and record one animation frame per sample.

    Parameters
    ----------
    t_s : (n,) s; joints_m : (n, 5, 3) m
    impact_index : int or None
        Row of the impact instant (the impact marker appears there).
    fps_sim : float
        Samples per simulated second.
    slow_motion : float
        Playback is this many times slower than real time.
    hold_s : float
        Simulated time the impact pose is held after impact.

    Returns
    -------
    meshcat.animation.Animation, impact frame number (or None)
    """
    from meshcat.animation import Animation

    t = np.asarray(t_s, float)
    J = np.asarray(joints_m, float)
    t_end = t[-1] if impact_index is None else t[int(impact_index)]
    n = max(2, int(np.ceil((t_end - t[0]) * fps_sim)) + 1)
    ts = np.linspace(t[0], t_end, n)
    frames = np.empty((n, J.shape[1], 3))
    for r in range(J.shape[1]):
        for c in range(3):
            frames[:, r, c] = np.interp(ts, t, J[:, r, c])
    n_hold = int(round(hold_s * fps_sim)) if impact_index is not None else 0
    anim = Animation(default_framerate=fps_sim / slow_motion)
    impact_frame = n - 1 if impact_index is not None else None
    for i in range(n + n_hold):
        pose = frames[min(i, n - 1)]
        with anim.at_frame(vis, i) as frame:
            draw_pose(frame, pose)  # the same function as the live view
            if impact_frame is not None:  # boolean tracks are discrete: no fade-in before impact
                frame[ROOT]["impact_marker"].set_property("visible", "bool", i >= impact_frame)
    return anim, impact_frame


@dataclass(frozen=True)
class FallScene:
    """A fall trajectory ready to draw.

    Parameters
    ----------
    t_s : (n,) s
    joints_m : (n, 5, 3) m -- ankle, knee, hip, head top, hip contact point
    impact_index : int or None
    slow_motion : float -- playback slow-down factor
    """

    t_s: np.ndarray
    joints_m: np.ndarray
    impact_index: int | None = None
    slow_motion: float = 4.0

    @classmethod
    def from_fall(cls, fall, **kw) -> "FallScene":
        """From a ``hipfrac_core.body.fall.FallResult``."""
        J = np.asarray(fall.joint_positions_m, float)
        if J.ndim != 3 or J.shape[1:] != (5, 3):
            raise ValueError(f"expected joint_positions_m of shape (n, 5, 3), got {J.shape}")
        idx = fall.impact_index if fall.impacted else None  # a fall cut off at t_max has no impact frame
        return cls(t_s=np.asarray(fall.t_s, float), joints_m=J, impact_index=None if idx is None else int(idx), **kw)

    @property
    def impact_point_m(self):
        if self.impact_index is None:
            return None
        return self.joints_m[self.impact_index, _CONTACT]

    @property
    def impact_time_s(self):
        return None if self.impact_index is None else float(self.t_s[self.impact_index])

    def draw(self, vis, *, animate=True):
        """Build the scene on ``vis`` and (optionally) load the animation (paused)."""
        build_scene(vis, self.joints_m[0], impact_point_m=self.impact_point_m, trajectory_m=self.joints_m)
        _set_camera(vis, self.joints_m)
        if animate:
            anim, _ = record_animation(vis, self.t_s, self.joints_m, impact_index=self.impact_index,
                                       fps_sim=self.fps_sim, slow_motion=self.slow_motion)
            vis.set_animation(anim, play=False)
        return vis

    def show_pose_at(self, vis, t_s: float):
        """Live display: move the links on ``vis`` to time ``t_s`` (s)."""
        i = int(np.clip(np.searchsorted(self.t_s, t_s), 0, len(self.t_s) - 1))
        draw_pose(vis, self.joints_m[i])

    fps_sim: float = 200.0

    @property
    def impact_playback_s(self):
        """Playback time (s from the start of the animation) of the impact frame, or None."""
        if self.impact_index is None:
            return None
        t0, t_end = float(self.t_s[0]), float(self.t_s[self.impact_index])
        n = max(2, int(np.ceil((t_end - t0) * self.fps_sim)) + 1)
        return (n - 1) * self.slow_motion / self.fps_sim

    def static_html(self, *, player=True) -> str:
        """Self-contained HTML page of the scene with its animation (offline), with hipapp's player
        (play, pause, replay, a time slider; it plays once when the page opens) unless ``player=False``."""
        with _LOCK:
            vis = get_visualizer()
            self.draw(vis)
            page = vis.static_html()
        if player:
            page = page.replace("</body>", player_html(self) + "</body>", 1)
        return page


def player_html(scene: "FallScene") -> str:
    """hipapp's animation controls for a meshcat page (meshcat's own panel is hidden).

    Buttons play / pause / replay and a slider of the fall's time drive
    ``viewer.animator``; the page plays the fall once when it opens.
    ``window.hipapp_player`` reports ``plays`` and ``state`` (for tests).
    """
    t0 = float(scene.t_s[0])
    t_impact = scene.impact_time_s
    tau_impact = scene.impact_playback_s
    target, _ = camera_pose(scene.joints_m)
    cfg = {"t0": t0, "slow": float(scene.slow_motion), "target": three_xyz(target),
           "tImpact": None if t_impact is None else float(t_impact),
           "tauImpact": None if tau_impact is None else float(tau_impact)}
    import json

    return """
<style>
  .dg.ac, .dg.main { display: none !important; }
  #meshcat-pane { height: calc(100vh - 44px) !important; }
  #hipapp-player { position: fixed; left: 0; right: 0; bottom: 0; display: flex; gap: 8px; align-items: center;
    padding: 6px 10px; background: rgba(255,255,255,0.92); font: 14px sans-serif; z-index: 10; }
  #hipapp-player button { font: 14px sans-serif; padding: 3px 10px; cursor: pointer; }
  #hipapp-player input[type=range] { flex: 1; }
  #hipapp-time { min-width: 300px; }
</style>
<div id="hipapp-player">
  <button id="hipapp-play" title="play">&#9654; Play</button>
  <button id="hipapp-pause" title="pause">&#10074;&#10074; Pause</button>
  <button id="hipapp-replay" title="replay from the start">&#8634; Replay</button>
  <input id="hipapp-slider" type="range" min="0" max="1" step="0.001" value="0" aria-label="time of the fall">
  <span id="hipapp-time">loading the fall...</span>
</div>
<script>
(function () {
  const C = """ + json.dumps(cfg) + """;
  const P = window.hipapp_player = {plays: 0, state: "loading", tauImpact: C.tauImpact};
  const $ = (id) => document.getElementById(id);
  const slider = $("hipapp-slider"), label = $("hipapp-time");
  const anim = () => (typeof viewer !== "undefined" && viewer.animator && viewer.animator.duration > 0) ? viewer.animator : null;
  const now = (a) => a.actions.reduce((m, x) => Math.max(m, x.time), 0);
  const simTime = (tau) => C.tauImpact === null ? C.t0 + tau / C.slow : C.t0 + Math.min(tau, C.tauImpact) / C.slow;
  function play() {
    const a = anim(); if (!a) return;
    if (now(a) >= a.duration - 1e-6) a.reset();
    for (const x of a.actions) { x.paused = false; }
    a.play(); P.plays += 1; P.state = "playing";
  }
  function pause() { const a = anim(); if (a) { a.pause(); P.state = "paused"; } }
  function replay() { const a = anim(); if (!a) return; a.reset(); for (const x of a.actions) { x.paused = false; } a.play(); P.plays += 1; P.state = "playing"; }
  P.play = play; P.pause = pause; P.replay = replay;
  P.seek = (tau) => { const a = anim(); if (a) { a.pause(); a.seek(tau); P.state = "paused"; } };
  $("hipapp-play").onclick = play; $("hipapp-pause").onclick = pause; $("hipapp-replay").onclick = replay;
  slider.oninput = () => P.seek(parseFloat(slider.value));
  function tick() {
    const a = anim();
    if (a) {
      const tau = now(a);
      slider.max = a.duration; slider.value = tau; P.time = tau;
      const t = simTime(tau);
      label.textContent = "t = " + t.toFixed(3) + " s" + (C.tImpact === null ? " (no impact)" :
        (tau >= C.tauImpact - 1e-9 ? " \u00b7 impact at " + C.tImpact.toFixed(3) + " s (red disc)" : " \u00b7 impact at " + C.tImpact.toFixed(3) + " s"));
    }
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);
  // The scene's commands arrive asynchronously (the last set_animation is the fall's):
  // every animation is loaded paused, and the fall plays once 400 ms after the last one.
  let timer = null;
  const aim = () => {  // the orbit controls look at the fall's centre (meshcat's look at the origin)
    if (typeof viewer !== "undefined" && viewer.controls) {
      viewer.controls.target.set(C.target[0], C.target[1], C.target[2]);
      viewer.controls.update(); viewer.set_dirty();
    }
  };
  const schedule = () => { clearTimeout(timer); timer = setTimeout(() => { aim(); P.state = "ready"; replay(); }, 400); };
  if (typeof viewer !== "undefined" && viewer.animator) {
    const A = viewer.animator;
    // meshcat resets every action when the clip ends (the view jumps back to its
    // last pose with the slider at 0); hipapp's player holds the impact pose instead.
    A.update = function () {
      if (!this.playing) return;
      this.mixer.update(this.clock.getDelta());
      this.viewer.set_dirty();
      this.display_progress(now(this));
      if (this.actions.length && this.actions.every((x) => x.paused)) { this.pause(); P.state = "ended"; }
    };
    const load = viewer.animator.load.bind(viewer.animator);
    viewer.animator.load = (clips, options) => { load(clips, Object.assign({}, options || {}, {play: false})); schedule(); };
  }
  if (anim()) schedule();
})();
</script>
"""


def camera_pose(joints_m, *, fov_deg=75.0, aspect=2.2, margin=1.25):
    """(target_m, offset_m) of a camera that frames every pose of the fall.

    The target is the centre of the trajectory's bounding box; the camera
    looks at it from the side of the fall plane (perpendicular to the head's
    horizontal travel), a little above, far enough that the box's height
    (standing head top to the ground) and width fit the vertical field of
    view ``fov_deg`` (three.js's default camera) of a view ``aspect`` wide.
    Offset in meshcat's world frame (z up).
    """
    J = np.asarray(joints_m, float)
    pts = J.reshape(-1, 3)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    lo[2] = min(lo[2], 0.0)
    target = (lo + hi) / 2
    travel = J[-1, _HEAD, :2] - J[0, _HEAD, :2]
    if not np.linalg.norm(travel) > 1e-6:
        travel = np.array([1.0, 0.0])
    travel = travel / np.linalg.norm(travel)
    side = np.array([-travel[1], travel[0]])  # horizontal, perpendicular to the fall plane
    height = float(hi[2] - lo[2])
    width = float(np.abs((hi[:2] - lo[:2]) @ travel)) + 0.3
    half = max(height / 2, width / (2 * aspect)) * margin
    dist = half / np.tan(np.radians(fov_deg) / 2) + 0.3
    elev = np.radians(12.0)
    offset = np.array([side[0] * np.cos(elev), side[1] * np.cos(elev), np.sin(elev)]) * dist
    return target, offset


def three_xyz(p) -> list[float]:
    """meshcat's world point (z up) in three.js's world axes (y up): (x, z, -y)."""
    return [float(p[0]), float(p[2]), float(-p[1])]


def _set_camera(vis, joints_m):
    # meshcat's camera rotated/<object> sits under /Cameras/default, in three.js
    # y-up axes; its orbit controls look at the three.js origin, so the page's
    # player moves their target to the fall's centre (player_html).
    target, off = camera_pose(joints_m)
    vis["/Cameras/default"].set_transform(np.eye(4))
    vis["/Cameras/default/rotated/<object>"].set_property("position", three_xyz(target + off))


def srcdoc_iframe(html: str, *, height_px: int = 520, title: str = "fall animation") -> str:
    """An ``<iframe srcdoc>`` of ``html`` with & and " escaped (meshcat's rule).

    >>> srcdoc_iframe('<b a="1">&</b>', height_px=10)[:63]
    '<iframe title="fall animation" srcdoc="<b a=&quot;1&quot;>&amp;'
    """
    esc = html.replace("&", "&amp;").replace('"', "&quot;")
    return (
        f'<iframe title="{title}" srcdoc="{esc}" '
        f'style="width: 100%; height: {height_px}px; border: none"></iframe>'
    )


_LOCK = threading.RLock()
_VIS = None


def get_visualizer():
    """The process's meshcat Visualizer (its zmq server starts on first use)."""
    global _VIS
    with _LOCK:
        if _VIS is None or _VIS.window.server_proc is None or _VIS.window.server_proc.poll() is not None:
            import contextlib
            import io

            import meshcat

            with contextlib.redirect_stdout(io.StringIO()):  # meshcat prints its URL
                _VIS = meshcat.Visualizer()
        return _VIS


def shutdown() -> None:
    """Stop the meshcat server subprocess, if one was started."""
    global _VIS
    with _LOCK:
        if _VIS is not None and _VIS.window.server_proc is not None:
            _VIS.window.server_proc.kill()
            _VIS.window.server_proc.wait()
        _VIS = None


atexit.register(shutdown)
