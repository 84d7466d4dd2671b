"""Bad-input corpus, command lines: bad invocations of ``laeo-data`` and ``laeo``.

Each case asserts the exit status (1 runtime error, 2 usage error), one line on stderr that
names the problem and the argument or file, no traceback (unless ``--debug``), and that the
data on disk are untouched.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
from test_bad_input_files import flip_chunk, snapshot
from test_format import write

from laeo_algo import cli as algo_cli
from laeo_data import cli as data_cli

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


def run(main, argv: list[str], capsys) -> tuple[int, str, str]:
    """Exit status, stdout and stderr of one in-process CLI call."""
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse usage errors
        code = exc.code
    out, err = capsys.readouterr()
    return int(code or 0), out, err


def assert_one_line_error(err: str, *needles: str) -> None:
    assert "Traceback" not in err
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert lines, "no error message"
    last = lines[-1]
    assert "error:" in last
    # one error line (argparse prints its usage above it; loading prints which file it read)
    assert sum("error" in line.lower() for line in lines) == 1, lines
    for needle in needles:
        assert needle in last, (needle, last)


@pytest.fixture
def root(tmp_path, monkeypatch):
    data = tmp_path / "data"
    data.mkdir()
    monkeypatch.setenv("LAEO_DATA_DIR", str(data))
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return data


@pytest.fixture
def toy(root):
    path, *_ = write(root / "toy-v1.h5")
    return path


# --------------------------------------------------------------------------------------------
# laeo-data


@pytest.mark.parametrize(
    ("argv", "code", "needles"),
    [
        (["verify", "/nope/missing-v1.h5"], 1, ["/nope/missing-v1.h5", "no such file"]),
        (["info", "no_such_dataset"], 1, ["unknown dataset 'no_such_dataset'"]),
        (["verify", "no_such_dataset"], 1, ["unknown dataset"]),
        (["build", "no_such_dataset"], 2, ["no dataset recipe named 'no_such_dataset'"]),
        (["build", "fetch_push_medium_small", "--workers", "-1"], 2, ["--workers", "at least 1"]),
        (["build", "fetch_push_medium_small", "--workers", "0"], 2, ["--workers", "at least 1"]),
        (["build", "fetch_push_medium_small", "--workers", "two"], 2, ["--workers", "'two'"]),
        (["frobnicate"], 2, ["invalid choice"]),
        ([], 2, ["required"]),
    ],
)
def test_laeo_data_bad_invocations(root, capsys, argv, code, needles):
    before = snapshot(root)
    status, _out, err = run(data_cli.main, argv, capsys)
    assert status == code
    assert_one_line_error(err, *needles)
    assert snapshot(root) == before


def test_laeo_data_damaged_file_exits_1(root, toy, capsys):
    flip_chunk(toy, "train/observations", chunk=0)
    before = snapshot(root)
    for command in (["verify", str(toy)], ["info", str(toy)]):
        status, _out, err = run(data_cli.main, command, capsys)
        assert status == 1  # runtime error, not argparse's 2
        assert_one_line_error(err, str(toy), "corrupt", "Fix:")
    assert snapshot(root) == before


def test_laeo_data_debug_shows_the_traceback(root, capsys):
    for argv in (["--debug", "verify", "/nope.h5"], ["verify", "/nope.h5", "--debug"]):
        status, _out, err = run(data_cli.main, argv, capsys)
        assert status == 1
        assert "Traceback" in err and "DatasetError" in err
        assert err.strip().splitlines()[-1].startswith("laeo-data verify: error:")


def test_data_root_under_a_regular_file(tmp_path, monkeypatch, capsys):
    (tmp_path / "afile").write_text("x")
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path / "afile" / "datasets"))
    for argv in (["list"], ["info", "toy"], ["verify", "toy"]):
        status, _out, err = run(data_cli.main, argv, capsys)
        assert status == 1
        assert_one_line_error(err, "LAEO_DATA_DIR", "is a file, not a directory")
    assert (tmp_path / "afile").read_text() == "x"


@pytest.mark.parametrize(
    "argv", [["export-minari", "toy"], ["import-minari", "laeo/toy-v0", "out-v1.h5"]]
)
def test_minari_missing_says_how_to_install(root, toy, capsys, monkeypatch, argv):
    monkeypatch.setitem(sys.modules, "minari", None)  # import minari -> ImportError
    monkeypatch.chdir(root)
    before = snapshot(root)
    status, _out, err = run(data_cli.main, argv, capsys)
    assert status == 1
    assert_one_line_error(err, "pip install 'laeo[minari]'")
    assert snapshot(root) == before


def test_export_minari_bad_id_names_a_valid_one(root, toy, capsys):
    pytest.importorskip("minari")
    status, _out, err = run(data_cli.main, ["export-minari", str(toy), "laeo/toy.1x-v0"], capsys)
    assert status == 1
    assert_one_line_error(err, "not a valid Minari dataset id", "laeo/toyp1x-v0")


def test_list_shows_resolved_episode_counts(root, capsys):
    from laeo_data import recipes

    status, out, _err = run(data_cli.main, ["list"], capsys)
    assert status == 0
    checked = 0
    for name in recipes.known_names():
        recipe = recipes.get_recipe(name)
        if recipe.kind != "render" or recipe.episodes:
            continue
        # "episodes": 0 means all of the source recipe's episodes: the list shows that count
        source = recipes.get_recipe(str(recipe.render_from))
        line = next(line for line in out.splitlines() if f" {name} " in line)
        assert f"{source.episodes} ep" in line, line
        checked += 1
    assert checked >= 1  # the fetch_reach_image_* recipes


# --------------------------------------------------------------------------------------------
# laeo


def test_laeo_train_bad_dataset(root, tmp_path, capsys):
    junk = root / "junk-v1.h5"
    junk.write_text("not hdf5")
    out = tmp_path / "run"
    before = snapshot(root)
    cases = [
        (["train", "no_such_dataset"], ["unknown dataset 'no_such_dataset'"]),
        (["train", str(root / "missing-v1.h5")], ["missing-v1.h5", "no such file"]),
        (["train", str(junk)], [str(junk), "not an HDF5 file"]),
    ]
    for argv, needles in cases:
        status, _out, err = run(algo_cli.main, [*argv, "--out", str(out)], capsys)
        assert status == 1
        assert_one_line_error(err, *needles)
        assert not out.exists()  # the writability probe leaves nothing behind
    assert snapshot(root) == before


def test_laeo_train_too_many_success_examples(root, toy, tmp_path, capsys):
    out = tmp_path / "run"
    before = snapshot(root)
    argv = ["train", str(toy), "--num-success-examples", "500", "--out", str(out)]
    status, _out, err = run(algo_cli.main, argv, capsys)
    assert status == 1
    assert_one_line_error(err, "asked for 500 success examples, the pool holds 12", str(toy))
    assert not out.exists()
    assert snapshot(root) == before


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["--steps", "0"], ["--steps", "at least 1, got 0"]),
        (["--steps", "-5"], ["--steps", "at least 1, got -5"]),
        (["--eval-episodes", "0"], ["--eval-episodes"]),
        (["--checkpoint-every", "0"], ["--checkpoint-every"]),
        (["--num-success-examples", "0"], ["--num-success-examples"]),
        (["--eval-every", "-1"], ["--eval-every"]),
        (["--method", "nope"], ["--method"]),
        (["--method", "bc", "--actor-variant", "jensen"], ["--actor-variant", "--method bc"]),
        (
            ["--method", "oril", "--critic-variant", "td_infonce"],
            ["--critic-variant", "--method oril"],
        ),
        (["--critic-variant", "td"], ["--critic-variant"]),
    ],
)
def test_laeo_train_bad_arguments(root, toy, tmp_path, capsys, extra, needles):
    before = snapshot(root)
    status, _out, err = run(
        algo_cli.main, ["train", str(toy), "--out", str(tmp_path / "r"), *extra], capsys
    )
    assert status == 2
    assert_one_line_error(err, *needles)
    assert snapshot(root) == before


def test_laeo_train_unwritable_out_is_found_before_training(root, toy, tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    for out in (tmp_path / "afile", tmp_path / "afile" / "run"):
        status, _out, err = run(algo_cli.main, ["train", str(toy), "--out", str(out)], capsys)
        assert status == 2
        assert_one_line_error(err, "--out", str(out))
    assert (tmp_path / "afile").read_text() == "x"


def test_laeo_eval_bad_checkpoints(tmp_path, capsys):
    junk = tmp_path / "junk.msgpack"
    junk.write_bytes(b"\x00not a checkpoint")
    empty_run = tmp_path / "run"
    empty_run.mkdir()
    before = snapshot(tmp_path)
    for target in (tmp_path / "missing_run", empty_run, junk):
        status, _out, err = run(algo_cli.main, ["eval", str(target)], capsys)
        assert status == 1
        assert_one_line_error(err, str(target))
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["--episodes", "0"], ["--episodes", "at least 1, got 0"]),
        (["--episodes", "-1"], ["--episodes", "at least 1, got -1"]),
        (["--env", "Nope-v0"], ["--env 'Nope-v0' is not a registered gymnasium env", "LAEO/"]),
    ],
)
def test_laeo_eval_bad_arguments(tmp_path, capsys, extra, needles):
    status, _out, err = run(algo_cli.main, ["eval", str(tmp_path / "run"), *extra], capsys)
    assert status == 2
    assert_one_line_error(err, *needles)


def test_laeo_eval_unwritable_json(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    argv = ["eval", str(tmp_path / "run"), "--json", str(tmp_path / "afile" / "r.json")]
    status, _out, err = run(algo_cli.main, argv, capsys)
    assert status == 2
    assert_one_line_error(err, "--json")


def test_laeo_quickstart_bad_arguments(capsys):
    for extra in (["--steps", "0"], ["--episodes", "-3"]):
        status, _out, err = run(algo_cli.main, ["quickstart", *extra], capsys)
        assert status == 2
        assert_one_line_error(err, extra[0])


def test_laeo_debug_shows_the_traceback(tmp_path, capsys):
    status, _out, err = run(algo_cli.main, ["--debug", "eval", str(tmp_path / "none")], capsys)
    assert status == 1
    assert "Traceback" in err and "CheckpointError" in err
    assert err.strip().splitlines()[-1].startswith("laeo eval: error:")


@pytest.mark.slow
def test_console_scripts_exit_with_the_status(tmp_path):
    """The installed entry points pass main()'s return value to the shell."""
    import subprocess

    for script, argv in (("laeo-data", ["verify"]), ("laeo", ["eval"])):
        exe = Path(sys.executable).parent / script
        if not exe.exists():
            pytest.skip(f"{script} is not installed in this environment")
        proc = subprocess.run(
            [str(exe), *argv, str(tmp_path / "missing.h5")], capture_output=True, text=True
        )
        assert proc.returncode == 1, proc.stderr
        assert "Traceback" not in proc.stderr


def test_import_minari_unwritable_output_is_found_first(root, tmp_path, capsys):
    pytest.importorskip("minari")
    (tmp_path / "afile").write_text("x")
    for output, needle in (
        (tmp_path / "afile" / "out-v1.h5", "is not a writable directory"),
        (root, "is a directory"),
    ):
        status, _out, err = run(
            data_cli.main, ["import-minari", "laeo/never_made-v0", str(output)], capsys
        )
        assert status == 2
        assert_one_line_error(err, needle)
    # a good output but an unknown id: a runtime error naming the id
    argv = ["import-minari", "laeo/never_made-v0", str(tmp_path / "out-v1.h5")]
    status, _out, err = run(data_cli.main, argv, capsys)
    assert status == 1
    assert_one_line_error(err, "cannot open Minari dataset 'laeo/never_made-v0'")
    assert not (tmp_path / "out-v1.h5").exists()


def test_a_render_build_too_big_for_memory_is_refused_up_front(tmp_path, monkeypatch, capsys):
    from laeo_data import build as builder
    from laeo_data import fileio, recipes, shards
    from laeo_data.cli import main as data_main

    monkeypatch.setattr(fileio, "available_ram", lambda: 8 * 10**9)
    with pytest.raises(MemoryError, match="1,594,821 frames"):
        builder.build("fetch_push_image_medium", root=tmp_path, progress=False)
    assert not (tmp_path / recipes.get_recipe("fetch_push_image_medium").file_name).exists()
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    assert data_main(["build", "fetch_push_image_medium"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "39 GB" in err[0] and "8 GB available" in err[0], err
    # A set that fits is not refused by the check.
    shards.check_render_memory("fetch_push_image_0.1x", 3966)
