"""scripts/fit_pose.py, small: gradient descent through trail.refit and trail.closest_hit inside
one jitted step recovers a rigid transform of the bunny from a depth image."""

from __future__ import annotations

import importlib.util
import pathlib

import numpy as np

SCRIPT = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "fit_pose.py"


def _script():
    spec = importlib.util.spec_from_file_location("fit_pose", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fit_pose_recovers_the_transform():
    fit = _script().fit
    hist = fit("bunny", size=16, steps=25, angle=15.0, shift=0.1, lr=0.05, verbose=False, timings=False)
    assert np.all(np.isfinite(hist.loss))
    assert hist.loss[-1] < 0.2 * hist.loss[0]
    assert hist.rotation_error[0] == 15.0 or abs(hist.rotation_error[0] - 15.0) < 1e-3
    assert hist.rotation_error[-1] < 0.5 * hist.rotation_error[0]
    assert hist.translation_error[-1] < 0.5 * hist.translation_error[0]
    assert np.isfinite(hist.final).sum() > 0.3 * hist.final.size
