"""Bad input and faults (the third round): each case fails with an error naming what is wrong,
returns nothing wrong and hangs nowhere."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest

from dexman import cli, curate
from dexman.errors import DexmanError, InvalidInputError
from dexman.sources import synthetic


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    root = tmp_path_factory.mktemp("videos")
    spec = synthetic.SynthSpec(name="rest", frames=20, image_size=(48, 64), lift=0.0,
                               move=(0.0, 0.0), turn=0.0)  # fmt: skip
    synthetic.generate(spec, root / "rest", seed=0)
    return root


@pytest.mark.parametrize("flags, says", [
    (["--workers", "0"], "--workers: must be > 0"),
    (["--workers", "-1"], "--workers: must be > 0"),
    (["--workers", "two"], "--workers: not a number"),
    (["--ray-timeout", "0"], "--ray-timeout: must be > 0"),
])  # fmt: skip
def test_the_command_lines_numbers_are_bounded(videos, tmp_path, flags, says, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["curate", "--videos", str(videos), "--out", str(tmp_path / "o"), *flags])
    assert exc.value.code == 2 and says in capsys.readouterr().err


@pytest.mark.parametrize("flags, says", [
    (["--cameras", ""], "--cameras: view names"),
    (["--cameras", "head,,"], "--cameras: view names"),
    (["--image-size", "30000x30000"], "in [16, 4096]"),
    (["--image-size", "4096x4096"], "exceed"),
])  # fmt: skip
def test_views_that_cannot_be_made_are_refused_before_any_work(videos, tmp_path, flags, says,
                                                              capsys):  # fmt: skip
    out = tmp_path / "o"
    assert cli.main(["curate", "--videos", str(videos), "--out", str(out), *flags]) == 2
    assert says in capsys.readouterr().err
    assert not (out / ".work").exists()


def test_workers_are_checked_by_the_api_too(videos, tmp_path):
    for bad in (0, -1, 1.5):
        with pytest.raises(InvalidInputError, match="workers"):
            curate.curate(videos, tmp_path / "o", workers=bad)


def test_a_ray_address_where_nothing_listens_is_named_at_once(videos, tmp_path):
    pytest.importorskip("ray")
    t0 = time.monotonic()
    with pytest.raises(DexmanError, match=r"--address 127\.0\.0\.1:1: no Ray cluster"):
        curate.curate(videos, tmp_path / "o", executor="ray", address="127.0.0.1:1",
                      ray_timeout=5)  # fmt: skip
    assert time.monotonic() - t0 < 5 + 20


def test_a_ray_address_that_is_not_ray_fails_within_the_timeout(videos, tmp_path):
    """Something listens there but never answers as Ray: ``ray.init`` would wait on."""
    pytest.importorskip("ray")
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    port = server.getsockname()[1]
    t0 = time.monotonic()
    try:
        p = subprocess.run(
            [sys.executable, "-m", "dexman.cli", "curate", "--videos", str(videos), "--out",
             str(tmp_path / "o"), "--executor", "ray", "--address", f"127.0.0.1:{port}",
             "--ray-timeout", "5"],
            capture_output=True, text=True, timeout=120,
        )  # fmt: skip
    finally:
        server.close()
    assert p.returncode == 2, p.stderr[-2000:]
    assert f"--address 127.0.0.1:{port}: no Ray cluster answered within 5 s" in p.stderr
    assert time.monotonic() - t0 < 120
