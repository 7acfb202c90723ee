import argparse
import subprocess
import sys

import pytest

from lipcap.cli import build_parser, main
from lipcap.errors import LipcapError


def _commands(parser, prefix=()):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield prefix + (name,)
                yield from _commands(sub, prefix + (name,))


def test_every_command_has_help(capsys):
    cmds = list(_commands(build_parser()))
    assert ("demo",) in cmds and ("bench",) in cmds
    for cmd in cmds:
        with pytest.raises(SystemExit) as e:
            main([*cmd, "--help"])
        assert e.value.code == 0, cmd
        assert "usage: lipcap" in capsys.readouterr().out


def test_user_error_is_one_line_without_traceback(tmp_path):
    # a missing mesh sequence given to the demo's own loader path: through a real subprocess
    code = (
        "import sys; from lipcap.cli import main; from lipcap.meshseq import MeshSequence\n"
        "import lipcap.cli as c\n"
        "def boom(a):\n    MeshSequence(sys.argv[1])\n"
        "p = c.build_parser; c.build_parser = lambda: (lambda q: (q._subparsers._group_actions[0].choices['demo'].set_defaults(func=boom), q)[1])(p())\n"
        "sys.exit(main(['demo']))\n"
    )
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "missing")], capture_output=True, text=True)
    assert r.returncode == 1
    assert r.stderr.strip().count("\n") == 0
    assert r.stderr.startswith("lipcap: error: ") and "missing: no mesh sequence here" in r.stderr


def test_lipcap_error_message_is_single_line():
    assert str(LipcapError("a\n  b\tc")) == "a b c"
