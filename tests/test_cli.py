import json
import re
import subprocess
import sys

import pytest
import typer
from typer.testing import CliRunner

import seqpgm
from seqpgm.cli import app

runner = CliRunner()

COMMANDS = [
    [],
    ["demo"],
    ["mrf"],
    ["mrf", "infer-checkerboard"],
    ["mrf", "checkerboard"],
    ["rl"],
    ["rl", "train"],
    ["rl", "eval"],
    ["rl", "plot"],
    ["rl", "table"],
    ["rl", "sweep"],
    ["rl", "render"],
    ["rl", "skills"],
    ["rl", "skills", "duration"],
    ["rl", "skills", "sequence"],
    ["rl", "skills", "heatmap"],
    ["rl", "skills", "perturb"],
    ["market"],
    ["market", "validate"],
    ["market", "train"],
    ["market", "evaluate"],
    ["market", "table"],
    ["market", "consistency"],
    ["market", "sweep"],
]


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command):
    result = runner.invoke(app, [*command, "--help"])
    assert result.exit_code == 0, result.output
    assert "Usage" in result.output
    assert "<bool>" not in result.output  # a flag takes no value


def test_help_keeps_square_brackets():
    result = runner.invoke(app, ["mrf", "checkerboard", "--help"])
    assert "TOML with [board], [lssvm], [ssvm]" in " ".join(result.output.split())


def test_cli_import_loads_no_heavy_module():
    # what keeps `seqpgm --help` fast (timed in benchmarks/cli_startup.py)
    heavy = ("torch", "gymnasium", "pandas", "scipy", "matplotlib")
    probe = f"import sys, seqpgm.cli; print([m for m in {heavy!r} if m in sys.modules])"
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    assert proc.stdout.strip() == "[]"


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.output.strip() == f"seqpgm {seqpgm.__version__}"


def test_python_dash_m_runs_the_cli():
    proc = subprocess.run(
        [sys.executable, "-m", "seqpgm", "--version"], capture_output=True, text=True, check=False
    )
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"seqpgm {seqpgm.__version__}"


def test_infer_checkerboard_writes_figure_and_summary(tmp_path):
    result = runner.invoke(app, ["mrf", "infer-checkerboard", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert "pixel accuracy 100.00%" in result.output
    png = tmp_path / "inference.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((tmp_path / "inference.json").read_text())
    assert summary["pixel_accuracy"] == 1.0
    assert summary["backend"] == "separable"
    assert summary["unary_only_accuracy"] < 0.6


def test_existing_outputs_are_kept_unless_overwrite(tmp_path):
    (tmp_path / "inference.json").write_text("earlier results")
    proc = _run_cli("mrf", "infer-checkerboard", "--out", str(tmp_path), "--size", "32")
    assert proc.returncode == 1
    assert "already holds inference.json" in proc.stderr
    assert (tmp_path / "inference.json").read_text() == "earlier results"
    proc = _run_cli(
        "mrf", "infer-checkerboard", "--out", str(tmp_path), "--size", "32", "--overwrite"
    )
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "inference.json").read_text())["size"] == 32


def test_infer_checkerboard_with_a_graph_backend(tmp_path):
    result = runner.invoke(
        app,
        [
            "mrf",
            "infer-checkerboard",
            "--out",
            str(tmp_path),
            "--size",
            "64",
            "--backend",
            "pymaxflow",
        ],
    )
    assert result.exit_code == 0, result.output
    assert "(pymaxflow)" in result.output


def _run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "seqpgm", *args], capture_output=True, text=True, check=False
    )


def test_bad_input_is_one_line_without_traceback(tmp_path):
    proc = _run_cli("mrf", "infer-checkerboard", "--out", str(tmp_path), "--size", "100")
    assert proc.returncode == 1
    assert proc.stderr.strip().count("\n") == 0
    assert proc.stderr.startswith("seqpgm: error: size must be a multiple of square")
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "inference.png").exists()


def test_out_that_is_a_file_is_refused_and_kept(tmp_path):
    target = tmp_path / "taken"
    target.write_text("keep me")
    proc = _run_cli("mrf", "infer-checkerboard", "--out", str(target))
    assert proc.returncode == 1
    assert "exists and is not a directory" in proc.stderr
    assert target.read_text() == "keep me"


def test_unknown_option_value_is_a_usage_error(tmp_path):
    proc = _run_cli("mrf", "infer-checkerboard", "--out", str(tmp_path), "--backend", "gpu")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr


def test_demo_runs(tmp_path):
    result = runner.invoke(app, ["demo", "--out", str(tmp_path), "--quick"])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "mrf" / "inference.png").exists()
    assert (tmp_path / "mrf-learning" / "results.json").exists()
    assert (tmp_path / "market" / "consistency.png").exists()
    assert "| Market | DARNN+MRFs |" in result.output.replace("**", "")


def test_atomic_outputs_get_the_usual_file_mode(tmp_path):
    import os

    from seqpgm._util.io import write_json

    umask = os.umask(0o022)
    try:
        path = write_json(tmp_path / "out.json", {"a": 1})
    finally:
        os.umask(umask)
    assert os.stat(path).st_mode & 0o777 == 0o644
    assert json.loads(path.read_text()) == {"a": 1}


def test_the_installed_distribution_has_the_entry_point_and_version():
    """What `make demo` and users run: the `seqpgm` script, and the package's own version."""
    from importlib.metadata import distribution

    dist = distribution("seqpgm")
    assert dist.version == seqpgm.__version__
    scripts = {ep.name: ep.value for ep in dist.entry_points if ep.group == "console_scripts"}
    assert scripts == {"seqpgm": "seqpgm.cli:main"}


def _groups_and_commands():
    """(path, click command) of every group and command under `seqpgm`, root excluded."""
    root = typer.main.get_command(app)
    found, stack = [], [((), root)]
    while stack:
        path, command = stack.pop()
        for name, sub in getattr(command, "commands", {}).items():
            found.append(((*path, name), sub))
            stack.append(((*path, name), sub))
    return found


def _listed_summaries(help_text: str) -> dict[str, str]:
    """The 'Commands:' section of a help page: name → its summary, wrapped lines joined."""
    section = help_text.split("Commands:\n", 1)[1]
    summaries: dict[str, str] = {}
    name = None
    for line in section.splitlines():
        entry = re.match(r"^  (\S+)\s{2,}(.*)$", line)
        if entry:
            name, summaries[entry.group(1)] = entry.group(1), entry.group(2).strip()
        elif line.startswith("   ") and name is not None:
            summaries[name] += " " + line.strip()
    return summaries


@pytest.mark.parametrize("width", [80, 200])
def test_every_summary_in_the_help_reads_whole(width):
    # click makes a summary from the help's first sentence and cuts it there ("Stock movement
    # prediction (thesis ch.") or at the column's width ("…"): each one is given whole instead
    commands = _groups_and_commands()
    assert len(commands) > 20
    for path, command in commands:
        summary = command.short_help
        assert summary, f"seqpgm {' '.join(path)} has no short_help"
        assert summary.endswith((".", ")")) and summary.count("(") == summary.count(")"), summary
        parent = list(path[:-1])
        result = runner.invoke(app, [*parent, "--help"], terminal_width=width)
        assert result.exit_code == 0, result.output
        listed = _listed_summaries(result.output)
        assert listed[path[-1]] == summary, (path, listed[path[-1]])
