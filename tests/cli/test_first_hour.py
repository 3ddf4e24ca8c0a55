"""What a newcomer meets first, without a daemon: one-line errors with "did you mean", -v after
the command, the help's list of commands, check-config from stdin, the pick log's list and
traces, detect's overlays, every JSON field in docs/cli.md, and a pipe closed early."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from harvestd.cli import EXIT_PIPE_CLOSED, build_parser, main
from harvestd.config import HarvestdConfig
from harvestd.drivers.sim.render import Renderer
from harvestd.drivers.sim.scene import generate_scene
from harvestd.perception.overlay import BOX_COLOUR
from tests.cli.json_docs import PICK_RECORD, emitted, undocumented

HARVESTD = (sys.executable, "-m", "harvestd.cli")
REPO = Path(__file__).resolve().parents[2]


def _run(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*HARVESTD, *args], capture_output=True, text=True, input=stdin, check=False, timeout=120
    )


def _one_line(stderr: str) -> str:
    lines = stderr.splitlines()
    assert len(lines) == 1, stderr
    return lines[0]


# --- errors ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("argv", "says"),
    [
        (
            ["stauts"],
            "harvestd: argument COMMAND: invalid choice: 'stauts' (did you mean 'status'?)",
        ),
        (
            ["sim", "--fault", "seal-leek"],
            "harvestd sim: argument --fault: invalid choice: 'seal-leek' "
            "(did you mean 'seal-leak'?)",
        ),
        (
            ["sim", "--law", "lyapnov"],
            "harvestd sim: argument --law: invalid choice: 'lyapnov' (did you mean 'lyapunov'?)",
        ),
        (["pick", "--at", "100", "0", "0"], "harvestd pick: argument --at: 100 m is beyond +-10 m"),
        (
            ["status", "--wait", "-1"],
            "harvestd status: argument --wait: must be at least 0, got -1",
        ),
    ],
)
def test_a_usage_error_is_one_line_that_names_the_option(
    argv: list[str], says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exited:
        main(argv)
    assert exited.value.code == 2
    captured = capsys.readouterr()
    assert _one_line(captured.err).startswith(says)
    assert captured.out == ""


def test_a_name_like_nothing_known_lists_the_choices(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["zzzz"])
    line = _one_line(capsys.readouterr().err)
    assert "did you mean" not in line
    assert "(choose from 'check-config'" in line


def test_check_config_reads_stdin_and_names_it() -> None:
    ok = _run("check-config", "-", stdin=(REPO / "configs" / "robot.yaml").read_text())
    assert (ok.returncode, ok.stdout) == (0, "<stdin>: ok\n")
    bad = _run("check-config", "-", stdin="arm:\n  d1_m: 0.07\nperception:\n  detector: lerned\n")
    assert bad.returncode == 2
    assert _one_line(bad.stderr) == (
        "<stdin>:4: perception.detector: Input should be 'colour' or 'learned' "
        "(did you mean 'learned'?)"
    )


# --- -v, --help -----------------------------------------------------------------------------


def test_verbose_goes_before_or_after_the_command() -> None:
    quiet = _run("sim", "--picks", "1", "--json")
    before = _run("-v", "sim", "--picks", "1", "--json")
    after = _run("sim", "--picks", "1", "--json", "-v")
    assert quiet.returncode == before.returncode == after.returncode == 0, after.stderr
    assert '"level": "info"' not in quiet.stderr
    for run in (before, after):
        assert '"level": "info"' in run.stderr  # the planner's info lines
        assert '"level": "debug"' not in run.stderr
    both = _run("-v", "sim", "--picks", "1", "--json", "-v")  # -v twice: debug
    assert '"level": "debug"' in both.stderr


def test_the_help_lists_every_command_with_its_options() -> None:
    parser = build_parser()
    text = parser.format_help()
    commands = parser._subparsers._group_actions[0].choices
    assert len(commands) >= 15
    for name, command in commands.items():
        # Each command's line names each of its options.
        line = text[text.index(f"  harvestd {name} [") :].split("\n  harvestd ")[0]
        for action in command._actions:
            if action.option_strings:  # usage names an option by its first spelling
                flag = action.option_strings[0]
                assert f"[{flag}" in line or f"| {flag}" in line, (name, flag)


# --- sim, report ----------------------------------------------------------------------------


def test_sim_saves_traces_that_report_lists_and_draws(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "picks.db"
    assert main(["sim", "--picks", "3", "--db", str(db), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert main(["report", "--db", str(db), "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == f"{db}: 3 attempts"
    rows = lines[2:]
    assert len(rows) == 3
    assert all(row.split()[0].endswith(f"-000{i}") for i, row in enumerate(rows, 1))
    assert [row.split()[4] for row in rows].count("picked") == summary["picked"]
    assert all(" s  yes" in row for row in rows)  # every approach's trace saved

    assert main(["report", "--db", str(db), "--list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert [p["trace_saved"] for p in listed["picks"]] == [True] * 3

    pytest.importorskip("matplotlib")
    figure = tmp_path / "trace.png"
    # In a process of its own: matplotlib keeps the font files it used open.
    drawn = _run("report", "--db", str(db), "--trace", "last", "--plot", str(figure))
    assert drawn.returncode == 0, drawn.stderr
    assert f"pick {listed['picks'][-1]['pick_id']} attempt 1" in drawn.stdout
    assert figure.stat().st_size > 0


def test_report_list_refuses_a_plot_and_a_session_it_lacks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "picks.db"
    assert main(["sim", "--picks", "1", "--db", str(db), "--json"]) == 0
    capsys.readouterr()
    assert main(["report", "--db", str(db), "--list", "--plot", str(tmp_path / "x.png")]) == 2
    assert _one_line(capsys.readouterr().err).startswith("harvestd report: --list draws nothing")
    assert main(["report", "--db", str(db), "--list", "--session", "nope"]) == 2
    assert "no attempts in session 'nope'" in capsys.readouterr().err


# --- JSON fields, in docs/cli.md --------------------------------------------------------------


def test_every_field_sim_and_report_print_is_documented(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    db = tmp_path / "picks.db"
    assert main(["sim", "--picks", "3", "--db", str(db), "--json"]) == 0
    sim = json.loads(capsys.readouterr().out)
    assert main(["sim", "--picks", "1", "--fault", "link-loss", "--json"]) == 4
    link_loss = json.loads(capsys.readouterr().out)
    assert main(["report", "--db", str(db), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert main(["report", "--db", str(db), "--list", "--json"]) == 0
    listed = json.loads(capsys.readouterr().out)
    assert undocumented(emitted(sim) | emitted(link_loss), "`harvestd sim --json`") == []
    assert undocumented(emitted(report), "`harvestd report --json`") == []
    assert (
        undocumented(emitted(listed), "`harvestd report --list --json`", {"picks[]": PICK_RECORD})
        == []
    )
    pytest.importorskip("matplotlib")
    figure = str(tmp_path / "t.png")
    drawn = _run("report", "--db", str(db), "--trace", "last", "--plot", figure, "--json")
    assert drawn.returncode == 0, drawn.stderr
    trace = json.loads(drawn.stdout)
    heading = "`harvestd report --trace PICK_ID --json`"
    assert undocumented(emitted(trace), heading, {"record": PICK_RECORD}) == []


def test_a_field_missing_from_the_docs_is_found() -> None:
    """The check itself: a field the table lacks, at the top or nested, is reported."""
    assert undocumented({("picked",), ("new_figure",)}, "`harvestd sim --json`") == ["new_figure"]
    fields = {("records[]", "pick_id"), ("records[]", "new_field"), ("state",)}
    nested = {"records[]": PICK_RECORD}
    assert undocumented(fields, "`harvestd pick --json`", nested) == ["records[].new_field"]


def _rendered_frame(path: Path) -> None:
    config = HarvestdConfig()
    scene = generate_scene(config.sim.scene, np.random.default_rng(300))
    shot = Renderer(config.camera, np.random.default_rng(300)).render(scene)
    Image.fromarray(shot.rgb).save(path)


def test_detect_overlay_writes_each_image_with_its_boxes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    first, second = tmp_path / "a" / "frame.png", tmp_path / "b" / "frame.png"
    _rendered_frame(first)
    Image.new("RGB", (64, 48), (40, 90, 40)).save(second)  # leaves only: no apple
    out = tmp_path / "drawn"
    assert main(["detect", str(first), str(second), "--overlay", str(out), "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    boxes = results[0]["boxes"]
    assert boxes
    assert results[1]["boxes"] == []
    assert sorted(p.name for p in out.iterdir()) == ["frame-2.png", "frame.png"]
    drawn = np.asarray(Image.open(out / "frame.png").convert("RGB"))
    original = np.asarray(Image.open(first).convert("RGB"))
    assert drawn.shape == original.shape
    for x0, y0, x1, y1, _score in boxes:  # each box's outline in the box colour
        assert tuple(drawn[(y0 + y1) // 2, x0]) == BOX_COLOUR
        assert tuple(drawn[(y0 + y1) // 2, x1 - 1]) == BOX_COLOUR
    untouched = np.asarray(Image.open(out / "frame-2.png").convert("RGB"))
    assert (untouched == np.asarray(Image.open(second).convert("RGB"))).all()
    heading = "`harvestd detect --json`"
    assert undocumented(emitted(results), heading) == []
    assert main(["ik", "0.6876", "-0.0505", "0.011", "--json"]) == 0
    assert undocumented(emitted(json.loads(capsys.readouterr().out)), "`harvestd ik --json`") == []
    assert main(["fk", "0", "0", "0", "--json"]) == 0
    assert undocumented(emitted(json.loads(capsys.readouterr().out)), "`harvestd fk --json`") == []


def test_an_overlay_that_cannot_be_written_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    image = tmp_path / "frame.png"
    Image.new("RGB", (32, 32)).save(image)
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    assert main(["detect", str(image), "--overlay", str(blocker / "out")]) == 2
    assert _one_line(capsys.readouterr().err).startswith(f"harvestd detect: {blocker}/out")


# --- a pipe closed early ------------------------------------------------------------------------


def test_output_into_a_closed_pipe_ends_quietly() -> None:
    """``harvestd show-config | head -c 0``: the reader is gone before the first write."""
    proc = subprocess.Popen(
        [*HARVESTD, "show-config"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    assert proc.stdout is not None
    proc.stdout.close()  # nobody reads: every write fails with EPIPE
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == EXIT_PIPE_CLOSED
    assert err == b""  # no BrokenPipeError traceback, no "Exception ignored" at exit
