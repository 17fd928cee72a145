"""hipapp's Fall-step options: the fall height (standing or a protected drop)
and a user's torque recording, driven through AppState to the core (no browser).
"""
from __future__ import annotations

import numpy as np
import pytest

from hipapp.state import MAX_RECORDING_BYTES, AppState, InputError
from hipfrac_core.body.fall import FallOptions
from hipfrac_core.body.level import BodyLevelOptions, run_body_level


@pytest.fixture
def state(phantom):
    s = AppState(auto_compute=False)
    s.param.update(hip_image=phantom.image)
    return s


def _synthetic_angles():
    """A smooth sideways fall, t_s (n,) and q_rad (n, 3): alpha and gamma grow
    from the thesis's initial posture, beta stays within Eq. (A.4) for any
    adult body (|beta| < 25 deg), sampled at 200 Hz as in Section 4.4."""
    t = np.arange(0.0, 0.30 + 1e-9, 0.005)
    q0 = np.radians([9.78, 4.13, 12.7])
    qd0 = np.radians([46.9, 23.5, 37.2])
    acc = np.array([9.0, 1.0, 4.0])  # rad/s^2
    q = q0 + np.outer(t, qd0) + 0.5 * np.outer(t**2, acc)
    return t, q


def _angle_csv(t, q) -> bytes:
    rows = ["# synthetic recording, angles in degrees", "t_s,alpha_deg,beta_deg,gamma_deg"]
    rows += [f"{ti:.4f},{a:.6f},{b:.6f},{g:.6f}" for ti, (a, b, g) in zip(t, np.degrees(q))]
    return ("\n".join(rows) + "\n").encode()


def test_drop_height_controls_impact_velocity(state):
    state.recompute()
    v_stand = state.body_level.impact_velocity_m_s
    assert state.body_level_options().fall.drop_height_m is None  # standing: Section 4.2 start
    v = []
    for h in (0.05, 0.20, 0.40):
        state.param.update(fall_from="drop", drop_height_m=h)
        state.recompute()
        assert state.message("fall") is None
        assert state.body_level_options().fall.drop_height_m == pytest.approx(h)
        v.append(state.body_level.impact_velocity_m_s)
    # released from rest: a higher drop gives a faster impact (more potential energy)
    assert 0 < v[0] < v[1] < v[2]
    # a 40 cm drop from rest is slower than the standing fall with its initial velocities
    assert v[2] < v_stand
    state.reset_fall_defaults()
    assert state.fall_from == "standing"
    state.recompute()
    assert state.body_level.impact_velocity_m_s == pytest.approx(v_stand)


def test_drop_height_out_of_range_rejected(state):
    with pytest.raises(ValueError, match="drop_height_m.*0.4"):
        state.drop_height_m = 0.5
    with pytest.raises(ValueError, match="drop_height_m.*0.05"):
        state.drop_height_m = 0.01
    with pytest.raises(ValueError, match="fall_from"):
        state.fall_from = "ladder"
    assert state.drop_height_m == 0.20 and state.fall_from == "standing"


def test_recording_csv_accepted_and_used(state, tmp_path):
    t, q = _synthetic_angles()
    data = _angle_csv(t, q)
    rec = state.load_fall_recording(data, "trial-3.csv")
    assert rec.kind == "angles" and rec.n_samples == t.size and rec.duration_s == pytest.approx(0.30)
    np.testing.assert_allclose(rec.q_rad, q, atol=1e-8)
    # not used until the torque model is "recorded"
    assert "recording" not in state.fall_option_values()
    state.torques = "recorded"
    state.recompute()
    assert state.message("fall") is None, state.message("fall")
    fall = state.body_level.fall
    assert fall.torque_model == "recorded"
    # the fall starts from the recording's first sample, and its joint moments are not zero
    np.testing.assert_allclose(fall.q_rad[0], q[0], atol=2e-3)
    assert np.max(np.abs(fall.tau_n_m[0])) > 1.0
    # inverse dynamics re-substituted reproduces the recording while it lasts
    i = np.searchsorted(fall.t_s, 0.1)
    np.testing.assert_allclose(fall.q_rad[i], q[np.searchsorted(t, 0.1)], atol=5e-3)
    # the same as the core given the file itself
    path = tmp_path / "trial-3.csv"
    path.write_bytes(data)
    ref = run_body_level(state.body_setup.body, BodyLevelOptions(fall=FallOptions(torques="recorded", recording=str(path))))
    assert state.body_level.impact_velocity_m_s == pytest.approx(ref.impact_velocity_m_s, rel=1e-6)
    assert state.body_level.peak_impact_force_n == pytest.approx(ref.peak_impact_force_n, rel=1e-6)


def test_recording_in_the_body_stage_key(state):
    state.torques = "recorded"
    t, q = _synthetic_angles()
    state.load_fall_recording(_angle_csv(t, q), "a.csv")
    state.recompute()
    v_a = state.body_level.impact_velocity_m_s
    q2 = q.copy()
    q2[:, 0] = q[0, 0] + (q[:, 0] - q[0, 0]) * 1.3  # the same file name, a faster ankle rotation
    state.load_fall_recording(_angle_csv(t, q2), "a.csv")
    state.recompute()
    assert state.body_level.impact_velocity_m_s != pytest.approx(v_a, rel=1e-6)
    state.load_fall_recording(_angle_csv(t, q), "a.csv")
    state.graph.computed()
    state.recompute()
    assert "body" not in state.graph.computed()  # back to the first recording: served from the graph
    assert state.body_level.impact_velocity_m_s == pytest.approx(v_a, rel=1e-12)


@pytest.mark.parametrize(
    "data, match",
    [
        (b"", r"the recording file 'bad.csv' is empty"),
        (b"t_s,alpha_deg\n0,1\n0.1,2\n", r"could not read 'bad.csv' as a recording: angle recording needs 'beta_rad' or 'beta_deg'"),
        (b"t_s,alpha_deg,beta_deg,gamma_deg\n0,1,oops,3\n", r"could not read 'bad.csv' as a recording: recording file 'bad.csv': non-numeric value"),
        (b"t_s,alpha_deg,beta_deg,gamma_deg\n0,1,2,3\n0.1,1,2,3\n", r"a recording needs at least 6 samples, got 2"),
        (b"\xff\xfe\x00\x81binary", r"(it is not a text \(CSV\) file|is not UTF-8 text; expected a CSV file)"),
        (bytes(MAX_RECORDING_BYTES + 1), r"is 8\.000 MiB \(8,388,609 bytes\); the limit is 8\.000 MiB \(8,388,608 bytes\)$"),
    ],
)
def test_malformed_recording_plain_words(state, data, match):
    with pytest.raises(InputError, match=match) as exc:
        state.load_fall_recording(data, "bad.csv")
    assert "/tmp" not in str(exc.value) and "Traceback" not in str(exc.value)
    assert state.fall_recording is None


def test_impossible_recording_for_this_body_explained(state):
    t, q = _synthetic_angles()
    q[:, 1] = np.radians(80.0)  # knee angle beyond l1 sin(beta) <= l2 (Eq. A.4) for this body
    state.load_fall_recording(_angle_csv(t, q), "knee.csv")
    state.torques = "recorded"
    state.recompute()
    msg = state.message("fall")
    assert "the recording 'knee.csv' does not fit this body" in msg and "Eq. A.4" in msg


def test_recording_survives_head_circle_correction(state):
    t, q = _synthetic_angles()
    rec = state.load_fall_recording(_angle_csv(t, q), "trial.csv")
    state.torques = "recorded"
    state.auto_compute = True
    state.recompute()
    v0 = state.body_level.impact_velocity_m_s
    state.graph.computed()
    state.set_head_circle(100.0, 80.0, 30.0)  # re-runs segmentation (and FE), not the fall
    assert state.fall_recording is rec
    assert state.head_circle == (100.0, 80.0, 30.0)
    assert "body" not in state.graph.computed()
    assert state.body_level.fall.torque_model == "recorded"
    assert state.body_level.impact_velocity_m_s == v0
    state.reset_corrections()
    assert state.fall_recording is rec
