"""Estimator plugins reach curate's spawned workers: by an installed package's entry point,
and registered in code."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from dexman import curate
from dexman.errors import InvalidInputError
from dexman.perception import estimators
from dexman.perception.estimators import GrabCutMasks
from tests.test_curate import CONFIG, demo_src, videos_with  # noqa: F401 (a fixture)

PLUGIN = '''
import os
from pathlib import Path

from dexman.perception.estimators import GrabCutMasks


class MarkingMasks(GrabCutMasks):
    """GrabCut's masks, leaving the id of the process that made them."""

    source = "marking"

    def __call__(self, frames, first_mask, depth=None, person=None):
        Path(os.environ["DEXMAN_PLUGIN_MARKS"], f"plugin-{os.getpid()}").touch()
        return super().__call__(frames, first_mask, depth, person)
'''


class CodeMasks(GrabCutMasks):
    """Registered in code: GrabCut's masks, leaving the id of the process that made them."""

    source = "code-marking"

    def __call__(self, frames, first_mask, depth=None, person=None):
        Path(os.environ["DEXMAN_PLUGIN_MARKS"], f"code-{os.getpid()}").touch()
        return super().__call__(frames, first_mask, depth, person)


def install(site: Path, package: str, module: str | None, entry_points: str, monkeypatch) -> Path:
    """Installs ``package`` into the folder ``site`` as pip would (its module, if any, and a
    dist-info with ``entry_points``, the text of ``entry_points.txt``) and puts ``site`` on
    ``sys.path``, which spawned workers inherit. Returns the dist-info folder."""
    if module is not None:
        (site / package).mkdir(parents=True)
        (site / package / "__init__.py").write_text(module)
    info = site / f"{package}-0.1.dist-info"
    info.mkdir(parents=True)
    name = package.replace("_", "-")
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(entry_points)
    monkeypatch.syspath_prepend(str(site))
    return info


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """A package installed as pip would (its module and a dist-info with the entry point) on
    a folder of ``sys.path``, which spawned workers inherit."""
    entry = "[dexman.estimators]\nmasks.marking = dexman_plugin_fixture:MarkingMasks\n"
    install(tmp_path / "site", "dexman_plugin_fixture", PLUGIN, entry, monkeypatch)
    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.setenv("DEXMAN_PLUGIN_MARKS", str(marks))
    yield marks
    estimators._REGISTRY["masks"].pop("marking", None)


def _curate(tmp_path, demo_src, masks):  # noqa: F811
    cfg = curate.CurateConfig.from_dict({**CONFIG, "perception": {"masks": masks}})
    videos = videos_with(tmp_path, demo_src)
    return curate.curate(videos, tmp_path / "ds", cfg, workers=1, log=lambda m: None)


def test_an_installed_plugin_is_used_by_a_spawned_worker(tmp_path, plugin, demo_src):  # noqa: F811
    assert "marking" in estimators.names("masks")
    report = _curate(tmp_path, demo_src, "marking")
    (row,) = report["rows"]
    assert row["error"] is None and row["provenance"]["masks"].startswith("marking:")
    pids = {int(p.name.split("-")[1]) for p in plugin.glob("plugin-*")}
    assert pids and os.getpid() not in pids


def test_an_estimator_registered_in_code_reaches_the_workers(tmp_path, plugin, demo_src):  # noqa: F811
    estimators.register("masks", "code-marking", CodeMasks)
    try:
        report = _curate(tmp_path, demo_src, "code-marking")
    finally:
        estimators._REGISTRY["masks"].pop("code-marking")
    (row,) = report["rows"]
    assert row["error"] is None and row["provenance"]["masks"].startswith("code-marking:")
    pids = {int(p.name.split("-")[1]) for p in plugin.glob("code-*")}
    assert pids and os.getpid() not in pids


@pytest.mark.slow
def test_plugins_reach_ray_workers(tmp_path, plugin, demo_src, monkeypatch):  # noqa: F811
    """A local Ray's workers: the installed plugin (its folder on their PYTHONPATH, as a
    site-packages folder is) and one registered in code."""
    ray = pytest.importorskip("ray")
    site = str(plugin.parent / "site")
    here = Path(__file__).parent  # CodeMasks's module, importable on the workers as for a user's
    path = [site, str(here), str(here.parent), os.environ.get("PYTHONPATH", "")]
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(path))
    estimators.register("masks", "code-marking", CodeMasks)
    try:
        for name in ("marking", "code-marking"):
            cfg = curate.CurateConfig.from_dict({**CONFIG, "perception": {"masks": name}})
            videos = videos_with(tmp_path / name, demo_src)
            report = curate.curate(videos, tmp_path / name / "ds", cfg, executor="ray",
                                   workers=1, log=lambda m: None)  # fmt: skip
            (row,) = report["rows"]
            assert row["error"] is None and row["provenance"]["masks"].startswith(f"{name}:")
    finally:
        ray.shutdown()
        estimators._REGISTRY["masks"].pop("code-marking")
    for prefix in ("plugin", "code"):
        pids = {int(p.name.split("-")[1]) for p in plugin.glob(f"{prefix}-*")}
        assert pids and os.getpid() not in pids, prefix


def test_an_estimator_that_cannot_reach_the_workers_is_named(tmp_path, demo_src):  # noqa: F811
    estimators.register("masks", "local-only", lambda model=None, device="cpu": None)
    try:
        with pytest.raises(InvalidInputError, match=r"local-only.*cannot be sent"):
            _curate(tmp_path, demo_src, "local-only")
    finally:
        estimators._REGISTRY["masks"].pop("local-only")


def test_a_plugin_with_a_bad_name_or_import_is_named(tmp_path, monkeypatch):
    entry = "[dexman.estimators]\nhands.gone = no_such_mod:X\n"
    info = install(tmp_path / "site", "broken", None, entry, monkeypatch)
    from dexman.errors import DexmanError

    with pytest.raises(DexmanError, match=r"gone.*no_such_mod:X.*does not load"):
        estimators.create("hands", "gone")
    (info / "entry_points.txt").write_text("[dexman.estimators]\nnokind = no_such_mod:X\n")
    with pytest.raises(DexmanError, match=r"<kind>\.<name>"):
        estimators.names("hands")


def test_a_robot_plugin_is_loaded_by_its_name(tmp_path, monkeypatch):
    from dexman import robot
    from dexman.errors import RobotModelError

    module = (
        "from dexman.robot import _builtin_path\n\n\n"
        "def path():\n    return _builtin_path('g1_shadow')\n\n\n"
        "def nowhere():\n    return '/no/such/robot.xml'\n"
    )
    entry = (
        "[dexman.robots]\nmy_g1 = dexman_robot_fixture:path\nlost = dexman_robot_fixture:nowhere\n"
    )
    install(tmp_path / "site", "dexman_robot_fixture", module, entry, monkeypatch)
    r = robot.load("my_g1")
    assert r.name == "my_g1" and r.dof == robot.load("g1_shadow").dof
    with pytest.raises(RobotModelError, match=r"lost.*no file"):
        robot.load("lost")
    with pytest.raises(RobotModelError, match="plugin"):
        robot.load("nobody")
