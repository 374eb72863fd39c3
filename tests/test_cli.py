"""The command's structure: every rebuild step parses, options mean one thing everywhere,
and a start that drives no network loads no network library."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from forkctl.cli import COMMANDS, build_parser, main
from forkctl.zoo import REBUILD, step_argv


@pytest.mark.parametrize("small", [False, True], ids=["full", "small"])
def test_every_rebuild_step_is_a_command_line_that_parses(small, tmp_path):
    parser = build_parser()
    for step in REBUILD:
        argv = step_argv(step, tmp_path, small=small)
        for word in argv:  # what an earlier step would have made: files and folders
            if word.startswith(str(tmp_path)):
                path = Path(word)
                if path.suffix:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    path.touch()
                else:
                    path.mkdir(parents=True, exist_ok=True)
        args = parser.parse_args(argv)
        assert args.command == argv[0] and callable(args.run), step.name


def test_every_command_is_built_by_its_own_module_and_lists_in_the_help(capsys):
    full = build_parser()
    names = full._subparsers._group_actions[0].choices
    assert set(names) == set(COMMANDS)
    for name in COMMANDS:  # built alone, each command parses its own --help
        with pytest.raises(SystemExit) as exit:
            build_parser(only=name).parse_args([name, "--help"])
        assert exit.value.code == 0
    assert main(["--help"]) == 0
    printed = capsys.readouterr().out
    assert all(name in printed for name in COMMANDS)


def _options(name: str) -> dict[str, object]:
    parser = build_parser(only=name)._subparsers._group_actions[0].choices[name]
    return {a.option_strings[0]: a for a in parser._actions if a.option_strings}


def test_shared_options_mean_the_same_in_every_command():
    vehicles = {n: _options(n)["--vehicle"] for n in COMMANDS if "--vehicle" in _options(n)}
    assert {"eval", "demos", "train", "dagger", "learn-online", "teleop", "aisle"} <= set(vehicles)
    assert all(a.default == "kinematic" for a in vehicles.values())
    assert all("registered" in a.help and "module:factory" in a.help for a in vehicles.values())
    for name in ("eval", "bench"):  # one form: [POLICY=]FILE
        assert _options(name)["--checkpoint"].metavar == "[POLICY=]FILE"
    progress = [n for n in COMMANDS if "--no-progress" in _options(n)]
    assert all(_options(n)["--no-progress"].help == "no progress bars" for n in progress)


def test_a_checkpoint_names_its_policy_or_goes_to_the_one_policy_run(tmp_path, capsys):
    from forkctl.cli.options import checkpoints
    from forkctl.types import UserError

    weights = tmp_path / "w.pt"
    weights.write_bytes(b"")
    assert checkpoints(str(weights), ["cnn-lstm"]) == {"cnn-lstm": str(weights)}
    assert checkpoints([f"solar={weights}"], ["solar", "mpc"]) == {"solar": str(weights)}
    with pytest.raises(UserError, match="name the policy"):
        checkpoints([str(weights)], ["solar", "mpc"])
    with pytest.raises(UserError, match="not one of the policies"):
        checkpoints([f"qhebb={weights}"], ["solar"])
    assert main(["eval", "--policy", "stop", "--checkpoint", f"mpc={weights}"]) == 2
    assert "not one of the policies" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv",
    [
        ["--help"],
        ["eval", "--help"],
        ["bench", "--help"],
        ["zoo", "list"],
        ["eval", "--policy", "mpc", "--grid", "domain", "--samples", "1", "--attempts", "1"]
        + ["--workers", "0", "--no-progress", "--no-noise"],
    ],
    ids=lambda argv: " ".join(argv[:2]),
)
def test_commands_that_drive_no_network_import_no_network_library(argv):
    probe = (
        "import contextlib, io, json, sys\n"
        "from forkctl.cli import main\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    code = main({argv!r})\n"
        "print(json.dumps([code, [m for m in ('torch', 'onnxruntime') if m in sys.modules]]))\n"
    )
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    code, loaded = json.loads(done.stdout.strip().splitlines()[-1])
    assert code == 0 and loaded == []


def _command_options(parser, argv):
    """The option strings of the (sub)command ``argv`` runs."""
    while parser._subparsers is not None:
        choices = parser._subparsers._group_actions[0].choices
        if not argv or argv[0] not in choices:
            break
        parser, argv = choices[argv[0]], argv[1:]
    return {option for action in parser._actions for option in action.option_strings}


def test_every_rebuild_step_is_quiet_when_asked_and_reruns_over_its_own_output(tmp_path):
    """With the bars off every step whose command has them runs with ``--no-progress``,
    and every step whose command refuses its own earlier output without ``--force`` gets
    it (``dagger`` is started afresh instead), so that a second rebuild into the same
    work folder runs."""
    from forkctl.zoo.rebuild import command, command_line

    parser = build_parser()
    for step in REBUILD:
        argv = step_argv(step, tmp_path, small=False)
        options = _command_options(parser, argv)
        quiet = command_line(argv, progress=False)
        assert ("--no-progress" in quiet) == ("--no-progress" in options), step.name
        assert "--no-progress" not in command_line(argv, progress=True), step.name
        if "--force" in options and command(argv) != "dagger":
            assert quiet[-1] == "--force", step.name
