"""``shbmm completion bash``: a bash completion script made from the parser itself.

No extra dependency: the script lists every command, each command's options and
sub-commands, and the shipped experiments' names (for the commands that take an experiment),
as the parser had them when it was written; files complete everywhere else.
"""

from __future__ import annotations

import argparse

__all__ = ["bash_script"]

#: The commands whose first argument may be a shipped experiment's name (``shbmm list``).
_NAMED = ("run", "error-budget", "world-size", "model-order")


def _words(parser: argparse.ArgumentParser) -> tuple[list[str], list[str]]:
    """The options of ``parser`` and the names of its sub-commands."""
    opts, subs = [], []
    for action in parser._actions:  # argparse has no public list of them (shtab reads it too)
        opts += [o for o in action.option_strings if o.startswith("--") or len(o) == 2]
        if isinstance(action, argparse._SubParsersAction):
            subs += list(action.choices)
        elif not action.option_strings and action.choices:  # figure scene|shadows
            subs += [str(c) for c in action.choices]
    return opts, subs


def _subparsers(parser: argparse.ArgumentParser) -> dict:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def bash_script(parser: argparse.ArgumentParser, names: list[str]) -> str:
    """The completion script for ``parser`` (the ``shbmm`` one); ``names`` are the shipped
    experiments completed after the commands that take one."""
    top_opts, commands = _words(parser)
    cases = []
    for name, cmd in _subparsers(parser).items():
        opts, subs = _words(cmd)
        extra = names if name in _NAMED else []
        cases.append(f'    {name}) words="{" ".join(opts + subs + extra)}" ;;')
    return "\n".join(
        [
            '# bash completion for shbmm: eval "$(shbmm completion bash)" in ~/.bashrc',
            "_shbmm() {",
            '  local cur="${COMP_WORDS[COMP_CWORD]}" cmd="" i words=""',
            "  for ((i = 1; i < COMP_CWORD; i++)); do",
            '    case "${COMP_WORDS[i]}" in -*) ;; *) cmd="${COMP_WORDS[i]}"; break ;; esac',
            "  done",
            '  if [ -z "$cmd" ]; then',
            f'    COMPREPLY=($(compgen -W "{" ".join(commands + top_opts)}" -- "$cur"))',
            "    return",
            "  fi",
            '  case "$cmd" in',
            *cases,
            "  esac",
            '  COMPREPLY=($(compgen -W "$words" -- "$cur"))',
            '  [[ "$cur" == -* ]] || COMPREPLY+=($(compgen -f -- "$cur"))',
            "}",
            "complete -o filenames -F _shbmm shbmm",
            "",
        ]
    )
