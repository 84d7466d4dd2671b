"""Pictures and Minari from the command line: ``laeo eval --video``, ``laeo-data show
--filmstrip``, ``export-minari``'s env spec, and their bad invocations."""

from __future__ import annotations

import json

import numpy as np
import pytest
from algo_helpers import PointEnv, point_dataset, tiny
from test_bad_input_cli import assert_one_line_error, run

from laeo_algo import cli as algo_cli
from laeo_data import cli as data_cli
from laeo_data.pictures import BORDER, FAILURE_RGB, NEUTRAL_RGB, SUCCESS_RGB, mark

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


SMALL = "fetch_push_medium_small"


def _colour_near(pixel, rgb, tol: int = 40) -> bool:
    return bool(np.all(np.abs(np.asarray(pixel[:3], int) - np.asarray(rgb)) <= tol))


def test_mark_frames_and_captions():
    frame = np.zeros((64, 64, 3), np.uint8)
    ok, bad, neither = (mark(frame, s, "t=3", 128) for s in (True, False, None))
    assert ok.shape == (128 + 2 * BORDER + 16, 128 + 2 * BORDER, 3)
    assert tuple(ok[1, 1]) == SUCCESS_RGB and tuple(bad[1, 1]) == FAILURE_RGB
    assert tuple(neither[1, 1]) == NEUTRAL_RGB
    assert ok[-16:].max() > 200  # the caption's white text (anti-aliased)


@pytest.fixture
def small_root(build_small, monkeypatch, tmp_path):
    path = build_small(SMALL)
    monkeypatch.setenv("LAEO_DATA_DIR", str(path.parent))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return path.parent


@pytest.mark.slow  # builds datasets
def test_filmstrip_of_a_small_state_set(small_root, tmp_path, capsys):
    import laeo_data

    ds = laeo_data.load(SMALL, quiet=True)
    succeeded = ds.train.episode_success()
    win, lose = int(np.flatnonzero(succeeded)[0]), int(np.flatnonzero(~succeeded)[0])
    for episode in (win, lose):
        out = tmp_path / f"strip{episode}.png"
        argv = ["show", SMALL, "--episode", str(episode), "--filmstrip", str(out), "--frames", "6"]
        status, text, err = run(data_cli.main, argv, capsys)
        assert status == 0, err
        assert f"wrote {out} (6 frames at steps 0, 10, 20, 30, 40, 50;" in text
        from PIL import Image

        with Image.open(out) as im:
            pic = np.asarray(im.convert("RGB"))
        tile_w, tile_h = 2 * 64 + 2 * BORDER, 2 * 64 + 2 * BORDER + 16  # 64 px frames, x2
        assert pic.shape == (32 + tile_h, 6 * tile_w, 3)  # title strip + one row of tiles
        flags = ds.train.episode(episode)["success"]
        last_tile_corner = pic[32 + 1, 5 * tile_w + 1]
        first_tile_corner = pic[32 + 1, 1]
        if episode == win:  # the last state of this episode is a success, its first is not
            assert flags[50] and not flags[0]
            assert _colour_near(last_tile_corner, SUCCESS_RGB)
            assert _colour_near(first_tile_corner, NEUTRAL_RGB)
        else:
            assert _colour_near(first_tile_corner, FAILURE_RGB)
            assert _colour_near(last_tile_corner, FAILURE_RGB)


@pytest.mark.slow  # builds datasets
def test_eval_video_marks_each_episode(small_root, tmp_path, capsys):
    import imageio.v3 as iio

    import laeo_algo
    import laeo_data

    ds = laeo_data.load(SMALL, quiet=True)
    run_dir = tmp_path / "run"
    laeo_algo.fit(ds, tiny("laeo"), steps=20, eval_every=0, progress=False, checkpoint_dir=run_dir)
    video, summary = tmp_path / "ev.gif", tmp_path / "ev.json"
    argv = ["eval", str(run_dir), "--episodes", "3", "--video", str(video)]
    argv += ["--video-episodes", "2", "--json", str(summary)]
    status, text, err = run(algo_cli.main, argv, capsys)
    assert status == 0, err
    assert "pre-solved resets skipped" in text or "pre-solved reset skipped" in text
    result = json.loads(summary.read_text())
    shown = result["video"]["episodes"]
    assert len(shown) == 2 and all(e["frames"] == 51 for e in shown)  # reset + 50 steps
    assert [e["success"] for e in shown] == result["successes"][:2]
    frames = iio.imread(video, index=None)
    assert frames.shape[:3] == (102, 4 * 64 + 2 * BORDER + 16, 4 * 64 + 2 * BORDER)
    for i, e in enumerate(shown):
        corner = frames[i * 51 + 5][1, 1]
        assert _colour_near(corner, SUCCESS_RGB if e["success"] else FAILURE_RGB)
    assert f"video: {video} (102 frames of 268x284" in text


@pytest.mark.slow  # builds datasets
def test_export_minari_records_the_env_spec(small_root, capsys):
    minari = pytest.importorskip("minari")
    status, text, err = run(data_cli.main, ["export-minari", SMALL], capsys)
    assert status == 0, err
    dataset_id = f"laeo/{SMALL}-v0"
    assert "env spec LAEO/FetchPush-v0 recorded" in text
    where = text.split(" to ", 1)[1].split(" (")[0]
    from pathlib import Path

    assert (Path(where) / "data").is_dir()
    env = minari.load_dataset(dataset_id).recover_environment()  # Minari's own call
    try:
        obs, info = env.reset(seed=0)
        assert obs.shape == (25,) and "is_success" in info
        assert env.spec.id == "LAEO/FetchPush-v0"
    finally:
        env.close()


# --------------------------------------------------------------------------------------------
# bad invocations


@pytest.fixture
def point_run(tmp_path, monkeypatch):
    """A checkpoint of a tiny agent for the 2-D point env, which cannot render."""
    import gymnasium as gym

    import laeo_algo

    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path / "data"))
    if "LAEOTest/Point-v0" not in gym.registry:
        gym.register("LAEOTest/Point-v0", entry_point=PointEnv, max_episode_steps=10)
    run_dir = tmp_path / "run"
    ds = point_dataset(episodes=10)
    laeo_algo.fit(ds, tiny("laeo"), steps=10, eval_every=0, progress=False, checkpoint_dir=run_dir)
    return run_dir


@pytest.mark.slow
def test_video_on_an_env_that_cannot_render(point_run, tmp_path, capsys):
    out = tmp_path / "v.gif"
    argv = ["eval", str(point_run), "--env", "LAEOTest/Point-v0", "--video", str(out)]
    status, _text, err = run(algo_cli.main, argv, capsys)
    assert status == 1
    assert_one_line_error(err, "--video", "LAEOTest/Point-v0", "cannot", "drop --video")
    assert not out.exists()


def test_eval_video_bad_invocations(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    run_dir = tmp_path / "run"
    cases = [
        (["--video", str(tmp_path / "v.avi")], 2, ["--video", "end the file name in .mp4 or .gif"]),
        (["--video", str(tmp_path / "afile" / "v.gif")], 2, ["--video", "afile"]),
        (["--video", str(tmp_path)], 2, ["--video", "is a directory"]),
        (["--video", str(tmp_path / "v.gif")], 1, [str(run_dir)]),  # missing run dir
        (["--video", str(tmp_path / "v.gif"), "--video-episodes", "0"], 2, ["--video-episodes"]),
    ]  # fmt: skip
    for extra, code, needles in cases:
        status, _text, err = run(algo_cli.main, ["eval", str(run_dir), *extra], capsys)
        assert status == code, (extra, err)
        assert_one_line_error(err, *needles)
    assert (tmp_path / "afile").read_text() == "x" and not (tmp_path / "v.gif").exists()


def test_show_bad_invocations(tmp_path, monkeypatch, capsys):
    from test_format import write

    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    toy, *_ = write(tmp_path / "toy-v1.h5")
    (tmp_path / "afile").write_text("x")
    cases = [
        (["show", str(toy), "--episode", "99"], 2, ["--episode 99", "episodes 0..9"]),
        (["show", str(toy), "--episode", "-1"], 2, ["--episode", "at least 0"]),
        (["show", str(toy), "--filmstrip", str(tmp_path / "s.jpg")], 2, ["--filmstrip", ".png"]),
        (["show", str(toy), "--filmstrip", str(tmp_path / "afile" / "s.png")], 2, ["--filmstrip", "not a writable directory"]),
        (["show", "fetch_push_medum_small"], 1, ["unknown dataset", "did you mean 'fetch_push_medium_small'?"]),
        (["show", str(tmp_path / "missing-v1.h5")], 1, ["missing-v1.h5", "no such file"]),
    ]  # fmt: skip
    for argv, code, needles in cases:
        status, _text, err = run(data_cli.main, argv, capsys)
        assert status == code, (argv, err)
        assert_one_line_error(err, *needles)
    # the toy's env (LAEO/FetchPush-v0 with a made-up kwarg) cannot be built to render it
    status, _text, err = run(
        data_cli.main, ["show", str(toy), "--filmstrip", str(tmp_path / "s.png")], capsys
    )
    assert status == 1
    assert_one_line_error(err)
    assert not (tmp_path / "s.png").exists() and (tmp_path / "afile").read_text() == "x"
