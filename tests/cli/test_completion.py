"""``shbmm completion bash`` (issue 28 §6): the script completes commands, options and shipped
experiments' names, checked in bash itself."""

import shutil
import subprocess

import pytest

from shbmm.cli import build_parser, main


def _complete(script: str, words: list[str]) -> set[str]:
    line = " ".join(f"'{w}'" for w in words)
    probe = (
        f"{script}\nCOMP_WORDS=({line}); COMP_CWORD={len(words) - 1}; _shbmm; "
        'printf "%s\\n" "${COMPREPLY[@]}"'
    )
    out = subprocess.run(["bash", "-c", probe], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_bash_completes_commands_options_and_shipped_names(capsys, tmp_path, monkeypatch):
    assert main(["completion", "bash"]) == 0
    script = capsys.readouterr().out
    monkeypatch.chdir(tmp_path)  # no files here to complete
    commands = set(build_parser()._subparsers._group_actions[0].choices)
    assert _complete(script, ["shbmm", ""]) >= commands
    assert _complete(script, ["shbmm", "ru"]) == {"run"}
    assert _complete(script, ["shbmm", "run", "--wo"]) == {"--workers"}
    assert _complete(script, ["shbmm", "-q", "run", "table1_p"]) == {
        "table1_paper",
        "table1_paper_auto",
        "table1_paper_auto5",
    }
    assert _complete(script, ["shbmm", "figure", "sh"]) == {"shadows"}
    (tmp_path / "mine.toml").write_text("")
    assert "mine.toml" in _complete(script, ["shbmm", "run", "mi"])
