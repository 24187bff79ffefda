"""``geocbf completion bash``: the script completes what the parser has (run in a real bash)."""

from __future__ import annotations

import shutil
import subprocess

from geocbf_spec.cli import build_parser, main
from geocbf_spec.completion import parser_words

BASH = shutil.which("bash") or "/bin/bash"


def _complete(script: str, words: list[str]) -> list[str]:
    line = " ".join(f"'{w}'" for w in words)
    prog = f"{script}\nCOMP_WORDS=({line}); COMP_CWORD={len(words) - 1}; _geocbf; "
    prog += 'printf "%s\\n" "${COMPREPLY[@]}"'
    out = subprocess.run([BASH, "-c", prog], capture_output=True, text=True, check=True)
    return [w for w in out.stdout.splitlines() if w]


def test_bash_completion_follows_the_parser(capsys, tmp_path):
    assert main(["completion", "bash"]) == 0
    script = capsys.readouterr().out
    top, subs = parser_words(build_parser())
    assert {"check", "simulate", "verify", "testgen", "schema"} <= set(subs)
    assert _complete(script, ["geocbf", "sim"]) == ["simulate"]
    assert "--version" in top and _complete(script, ["geocbf", "--vers"]) == ["--version"]
    assert _complete(script, ["geocbf", "--debug", "ver"]) == ["verify"]
    assert _complete(script, ["geocbf", "verify", "--cer"]) == ["--certify"]
    assert set(_complete(script, ["geocbf", "simulate", "--anim"])) == {
        "--animate",
        "--animate-speed",
    }
    # every option of every subcommand is offered after that subcommand
    for name, opts in subs.items():
        assert set(_complete(script, ["geocbf", name, "--"])) == set(opts)
    # elsewhere: file names
    (tmp_path / "spec_a.yaml").write_text("x")
    got = _complete(script, ["geocbf", "check", str(tmp_path / "spec_")])
    assert got == [str(tmp_path / "spec_a.yaml")]


def test_completion_refuses_an_unknown_shell(capsys):
    assert main(["completion", "fish"]) == 2
    assert "invalid choice" in capsys.readouterr().err
