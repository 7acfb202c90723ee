"""One set of command-line conventions across the verb table: -o/--output, --json, -q, -v, exit statuses."""

import argparse
import subprocess
import sys

import pytest

from lipcap.cli import _leaf_parsers, build_parser, main

#: verbs that write an artefact at a path the user names
WRITERS = {"rig boards", "rig render", "rig speech", "calibrate", "disparity", "register", "template",
           "manifold build", "manifold report", "synth", "view", "demo", "export", "bench generator", "reconstruct"}
#: verbs that write only into the folder they are given
IN_TAKE = set()


def _verbs():
    parser = build_parser()
    out = {}

    def walk(p, prefix):
        for a in p._actions:
            if isinstance(a, argparse._SubParsersAction):
                for name, sp in a.choices.items():
                    if list(_leaf_parsers(sp)) == [sp]:
                        out[" ".join(prefix + (name,))] = sp
                    walk(sp, prefix + (name,))

    walk(parser, ())
    return out


VERBS = _verbs()


def _options(p):
    return {o for a in p._actions for o in a.option_strings}


def test_the_verb_table_is_covered():
    assert WRITERS | IN_TAKE <= set(VERBS)


@pytest.mark.parametrize("verb", sorted(VERBS))
def test_every_verb_has_json_quiet_and_verbose(verb):
    opts = _options(VERBS[verb])
    assert {"--json", "-q", "--quiet", "-v", "--verbose"} <= opts, verb


@pytest.mark.parametrize("verb", sorted(WRITERS))
def test_every_verb_that_writes_has_dash_o_and_output(verb, capsys):
    assert {"-o", "--output"} <= _options(VERBS[verb]), verb
    with pytest.raises(SystemExit) as e:
        main([*verb.split(), "--help"])
    assert e.value.code == 0
    assert "-o" in capsys.readouterr().out


def test_usage_errors_exit_2_and_bad_data_exits_1(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["manifold", "build"])  # a missing argument: argparse's own usage error
    assert e.value.code == 2
    assert main(["reconstruct", str(tmp_path), "--frames", "5:2"]) in (1, 2)
    capsys.readouterr()
    assert main(["synth", str(tmp_path / "no-model"), "--text", "hello", "-o", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("lipcap: error: ") and len(err.strip().splitlines()) == 1


def test_progress_bars_only_on_a_terminal(tmp_path):
    # stderr is a pipe here: no bar may be drawn, even with progress asked for
    code = ("from lipcap.parallel import run_tasks; import math;"
            "run_tasks(math.sqrt, [1.0, 4.0, 9.0], jobs=1, desc='bars', progress=True)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and "bars" not in r.stderr and "%" not in r.stderr


def test_quiet_hides_warnings_info_and_verbose_shows_debug(capsys):
    import logging

    from lipcap.console import configure, log

    configure(quiet=True)
    log.info("an info line")
    log.warning("a warning line")
    err = capsys.readouterr().err
    assert "an info line" not in err and "lipcap: warning: a warning line" in err
    configure(verbose=True)
    log.debug("a debug line")
    assert "lipcap: debug: a debug line" in capsys.readouterr().err
    configure()
    assert log.level == logging.INFO


def test_a_missing_sequence_is_named_before_anything_about_the_display(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    assert main(["view", str(tmp_path / "nonexistent")]) == 1
    err = capsys.readouterr().err
    assert "nonexistent" in err and "display" not in err


def test_an_option_value_is_a_usage_error_and_a_bad_file_it_names_is_not(tmp_path, capsys):
    argv = ["synth", str(tmp_path / "no-model"), "--text", "hello", "-o", str(tmp_path / "o")]
    assert main(argv + ["--rate", "0"]) == 2  # the option's value
    assert main(argv) == 1  # the model it names
    bad = tmp_path / "bad.TextGrid"
    bad.write_bytes(b"\x00\x01 not a TextGrid")
    assert main(["synth", str(tmp_path / "no-model"), "--textgrid", str(bad), "-o", str(tmp_path / "o")]) == 1
    capsys.readouterr()
