"""Nothing a user cannot act on reaches the terminal: trimesh's short-sample warning and
MediaPipe's native logging go to the debug log."""

from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest


def test_a_short_even_sample_is_not_printed():
    """In a fresh process, as a user runs it (pytest's log capture would hide the warning)."""
    code = (
        "import trimesh, numpy as np\n"
        "from dexman import geom\n"
        "m = trimesh.creation.box((1.0, 0.001, 1.0))\n"
        "p = geom.sample_surface(np.asarray(m.vertices), np.asarray(m.faces), 5000, 0)\n"
        "print(len(p))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert int(run.stdout.split()[-1]) >= 2500
    assert "only got" not in run.stdout + run.stderr, run.stderr


def test_mediapipes_native_messages_go_to_the_log(capfd, caplog):
    pytest.importorskip("mediapipe")
    from dexman.perception.hands import detect_hands

    frames = np.zeros((3, 96, 128, 3), np.uint8)
    K = np.array([[100.0, 0, 64], [0, 100.0, 48], [0, 0, 1]])
    with caplog.at_level(logging.DEBUG, logger="dexman"):
        _kp, valid = detect_hands(frames, K)
        print("after")  # Python's own output still reaches the terminal
    out, err = capfd.readouterr()
    assert not valid.any()
    assert "XNNPACK" not in err and "W0000" not in err
    assert "after" in out
