"""The small things a daily CLI user meets: ``list``'s header and legend, quiet exit on a
closed pipe, ``info`` before a build, readable ``verify``, plain ``--help``, "did you mean",
a short ``repr`` of a dataset, the quickstart's plural and the shipped ``py.typed``."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from test_bad_input_cli import run
from test_format import write

from laeo_algo import cli as algo_cli
from laeo_data import cli as data_cli

pytestmark = pytest.mark.fast  # lane: fast, except the tests marked slow


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("LAEO_DATA_DIR", str(tmp_path))
    return tmp_path


def test_list_has_a_header_a_legend_sizes_and_aligned_columns(root, capsys):
    from laeo_data import recipes

    name = "fetch_push_medium_small"
    write(root / recipes.get_recipe(name).file_name)  # a stand-in file: "built"
    status, out, _err = run(data_cli.main, ["list"], capsys)
    assert status == 0
    lines = out.splitlines()
    header = lines[1]
    assert header.split() == ["built", "name", "ver", "env", "episodes", "band"]
    rows = lines[2 : 2 + len(recipes.known_names())]
    col = header.index("env")
    assert all(row[col - 2 : col] == "  " for row in rows)  # aligned, however long the names
    built = next(row for row in rows if f" {name} " in row)
    assert built.split()[1] in ("B", "kB", "MB")  # its size
    assert lines[-2].startswith("built: ") and lines[-1].startswith("band: ")  # the legend


def test_a_closed_pipe_ends_quietly():
    proc = subprocess.Popen(
        [sys.executable, "-m", "laeo_data.cli", "list"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader leaves before the first line, like `| head -0`
    err = proc.stderr.read().decode()
    proc.wait(timeout=120)
    assert proc.returncode == 141, err
    assert "Broken pipe" not in err and "Traceback" not in err


def test_info_before_a_build_shows_the_recipe_and_reference_scores(root, capsys):
    status, out, err = run(data_cli.main, ["info", "fetch_push_medium_small"], capsys)
    assert status == 0, err
    assert "not built yet" in out and "laeo-data build fetch_push_medium_small" in out
    assert "reference scores: random" in out and "expert" in out
    assert "build=True" not in out + err
    assert not list(root.glob("*.h5"))  # nothing was built


def test_verify_prints_readable_lines(root, capsys):
    toy, *_ = write(root / "toy-v1.h5")
    status, out, _err = run(data_cli.main, ["verify", str(toy)], capsys)
    assert status == 0
    assert "{" not in out
    assert f"{toy}: OK" in out and "content  sha256" in out
    assert "train    10 episodes" in out and "success examples  12" in out


def test_help_is_plain_and_lists_every_command(capsys):
    for main, commands in ((data_cli.main, ["show"]), (algo_cli.main, ["plot", "train", "eval"])):
        with pytest.raises(SystemExit):
            main(["--help"])
        out = capsys.readouterr().out
        assert "``" not in out
        for command in commands:
            assert command in out
    with pytest.raises(SystemExit):
        algo_cli.main(["train", "--help"])
    out = capsys.readouterr().out
    for flag in ("--set", "--show-config", "--tensorboard", "--log-every"):
        assert flag in out


@pytest.mark.parametrize(
    ("argv", "hint"),
    [
        (["info", "fetch_push_medum"], "did you mean 'fetch_push_medium'?"),
        (["build", "fetch_psh_medium"], "did you mean 'fetch_push_medium'?"),
    ],
)
def test_dataset_names_get_a_did_you_mean(root, capsys, argv, hint):
    status, _out, err = run(data_cli.main, argv, capsys)
    assert status in (1, 2)
    assert hint in err and len(err.strip().splitlines()) == 1
    assert "fetch_reach_image_hard" not in err  # not every name


def test_dataset_repr_is_its_summary():
    from algo_helpers import point_dataset

    ds = point_dataset(episodes=20)
    text = repr(ds)
    assert text == f"<Dataset {ds.summary()}>" and len(text.splitlines()) <= 6
    assert repr(ds.train).startswith("Split(20 episodes")


def test_quickstart_says_1_process():
    from laeo_algo.quickstart import QuickstartResult, report
    from laeo_algo.stats import SeedStats

    s = SeedStats.of([0.5])
    result = QuickstartResult("d", 10, 5, (0,), {"laeo": s, "bc": s}, {}, 1, 60.0)
    assert "with 1 process" in report(result) and "1 processes" not in report(result)


def test_packages_ship_py_typed():
    text = (ROOT / "pyproject.toml").read_text()
    for package in ("laeo_data", "laeo_algo"):
        assert (ROOT / package / "py.typed").is_file()
        assert f'"{package}" = ["py.typed"]' in text


def test_docs_pictures_are_committed_and_small():
    text = (ROOT / "docs" / "pictures.md").read_text()
    for name in ("filmstrip.png", "eval.gif", "curves.png"):
        path = ROOT / "docs" / "pictures" / name
        assert f"(pictures/{name})" in text
        assert 1_000 < path.stat().st_size < 300_000, (name, path.stat().st_size)
    readme = (ROOT / "README.md").read_text()
    for command in ("laeo plot", "--video", "--filmstrip", "laeo-data export-minari"):
        assert command in readme
