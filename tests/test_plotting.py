"""Figures and the animation: what they draw, checked against the kinematics' own identities."""

import types

import numpy as np
import pytest
from PIL import Image

import jaxleg
from jaxleg import plotting


def test_leg_points_are_the_hip_knee_and_tip_with_the_links_lengths():
    p = jaxleg.LegParams.default()
    q = np.random.default_rng(0).uniform(-1.2, 1.2, (16, 4))
    points = plotting.leg_points(p, q)
    assert points.shape == (16, 3, 3)
    np.testing.assert_allclose(points[:, 0], 0.0)  # the hip joints meet at the origin
    np.testing.assert_allclose(np.linalg.norm(points[:, 1], axis=-1), float(p.upper_length), rtol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(points[:, 2] - points[:, 1], axis=-1), float(p.lower_length),
                               rtol=1e-6)
    straight = plotting.leg_points(p, np.zeros((1, 4)))[0]  # q = 0: the leg along +z (to_mjcf's frames)
    np.testing.assert_allclose(straight[2], [0, 0, float(p.upper_length + p.lower_length)], atol=1e-6)


def test_animate_writes_one_gif_frame_per_requested_step_and_refuses_what_it_cannot_write(tmp_path):
    p = jaxleg.LegParams.default()
    t = np.arange(50) * 0.01
    q = np.stack([np.sin(t), 0.3 * t, 0 * t, 1 + 0 * t], axis=1)
    log = types.SimpleNamespace(t=t, q=q, q_ref=q, rel_error=np.linspace(0.2, 0.01, 50))
    out = plotting.animate(log, p, tmp_path / "leg.gif", frames=4)
    with Image.open(out) as gif:
        assert gif.n_frames == 4
        first = np.asarray(gif.convert("RGB"))
        gif.seek(3)
        last = np.asarray(gif.convert("RGB"))
    assert first.shape == last.shape and np.any(first != last)  # the leg moved
    with pytest.raises(ValueError, match=r"path = .*leg.png.*expected a name ending in .gif or .mp4"):
        plotting.animate(log, p, tmp_path / "leg.png")
    with pytest.raises(ValueError, match="frames = 0"):
        plotting.animate(log, p, tmp_path / "leg.gif", frames=0)
