"""`evaluate --video` of a MuJoCo task on a machine without a display (issue 31.3): a headless OpenGL backend
is chosen and named in one line, each episode is a progress line, and with no backend the error is one line
that names the fix."""

import json

import pytest
from typer.testing import CliRunner

from qdffdt_bench.cli import app
from qdffdt_bench.util import headless

pytestmark = pytest.mark.mujoco

TINY = ["--set", "data.collect_steps=600", "--set", "train.steps=4", "--set", "train.eval_every=4",
        "--set", "train.log_every=4", "--set", "train.checkpoint_every=4", "--set", "value.v_steps=4",
        "--set", "value.alpha_steps=4", "--set", "eval.episodes=1", "--set", "eval.n_envs=1",
        "--set", "eval.horizon=15"]


@pytest.fixture(scope="module")
def hopper_run(tmp_path_factory):
    """A 4-step hopper-medium run on a 600-step stand-in (collected from the committed actor), seconds."""
    root = tmp_path_factory.mktemp("video")
    mp = pytest.MonkeyPatch()
    mp.setenv("MINARI_DATASETS_PATH", str(root / "store"))
    try:
        res = CliRunner().invoke(app, ["run", "--suite", "mujoco", "--task", "hopper-medium", "--preset", "smoke",
                                       "--seeds", "1", "--out", str(root / "runs"), *TINY])
    finally:
        mp.undo()
    assert res.exit_code == 0, res.output
    return next((root / "runs").rglob("summary.json")).parent


@pytest.fixture
def no_display(monkeypatch):
    """No X or Wayland display and no MUJOCO_GL of the user's; the choice (made once per process) forgotten,
    and whatever this test sets in the environment undone afterwards."""
    for var in ("DISPLAY", "WAYLAND_DISPLAY", "MUJOCO_GL", "PYOPENGL_PLATFORM"):
        monkeypatch.setenv(var, "x")  # recorded, so that the teardown restores the variable as it was
        monkeypatch.delenv(var)
    monkeypatch.setattr(headless, "_chosen", None)


def test_video_of_a_mujoco_task_without_a_display(hopper_run, no_display, tmp_path):
    import imageio.v2 as imageio

    res = CliRunner().invoke(app, ["evaluate", str(hopper_run), "--episodes", "2", "--video", str(tmp_path / "v")])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    chosen = [line for line in lines if line.startswith("video: no display, so MuJoCo renders with MUJOCO_GL=")]
    assert len(chosen) == 1 and chosen[0].split("MUJOCO_GL=")[1].split()[0] in headless.BACKENDS, res.output
    # one progress line per episode (the evaluate command's LineProgress prints at every update)
    assert [line.split()[2] for line in lines if line.startswith("eval mujoco/hopper-medium ")] == ["1/2", "2/2"]
    videos = sorted((tmp_path / "v").glob("*.mp4"))
    assert len(videos) == 2
    frames = imageio.mimread(videos[0])
    assert len(frames) >= 2 and frames[0].ndim == 3 and frames[0].std() > 0  # real frames, not a blank context
    spec = json.loads((hopper_run / "spec.json").read_text())
    assert spec["eval"]["horizon"] == 15 and len(frames) <= 16


def test_no_headless_backend_is_one_line_naming_the_fix(hopper_run, no_display, tmp_path, monkeypatch):
    monkeypatch.setattr(headless, "probe", lambda backend: f"{backend} library not found")
    res = CliRunner().invoke(app, ["evaluate", str(hopper_run), "--episodes", "1", "--video", str(tmp_path / "v")])
    assert res.exit_code == 2
    errors = [line for line in res.output.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in res.output
    assert "egl: egl library not found; osmesa: osmesa library not found" in errors[0]
    assert "MUJOCO_GL=egl" in errors[0] and "xvfb-run" in errors[0]
    assert not list((tmp_path / "v").glob("*.mp4"))


def test_a_users_mujoco_gl_is_left_alone(hopper_run, no_display, tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    monkeypatch.setattr(headless, "probe", lambda backend: pytest.fail("probed although MUJOCO_GL was set"))
    res = CliRunner().invoke(app, ["evaluate", str(hopper_run), "--episodes", "1", "--video", str(tmp_path / "v")])
    assert res.exit_code == 0, res.output
    assert "video: no display" not in res.output and len(list((tmp_path / "v").glob("*.mp4"))) == 1
