"""Tables as text: Markdown (GitHub-flavoured, no extra dependency) and LaTeX-escaped cells,
shared by every report and study."""

from __future__ import annotations

import re

import pandas as pd

__all__ = ["latex_escape", "markdown_table"]


def markdown_table(df: pd.DataFrame, *, floatfmt: str = "{:.3f}", index: bool = True) -> str:
    """A GitHub-flavoured Markdown table of ``df`` (no extra dependency such as tabulate).

    A ``|`` in a cell is written ``\\|`` and a line break as a space, so every row has as many
    cells as the header.
    """
    frame = df.reset_index() if index else df

    def cell(v) -> str:  # a literal '|' would start a new column, a newline a new row
        text = floatfmt.format(v) if isinstance(v, float) else str(v)
        return " ".join(text.replace("|", "\\|").split())

    head = "| " + " | ".join(cell(c) for c in frame.columns) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([head, rule, *body])


_TEX = {
    "\\": r"\textbackslash{}",
    "&": r"\&",
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "_": r"\_",
    "{": r"\{",
    "}": r"\}",
    "~": r"\textasciitilde{}",
    "^": r"\textasciicircum{}",
    "→": r"$\to$",
    "–": "--",
    "↑": r"$\uparrow$",
    "↓": r"$\downarrow$",
    "β": r"$\beta$",
    "α": r"$\alpha$",
    "<": r"\textless{}",
    ">": r"\textgreater{}",
    "|": r"\textbar{}",
}


_TEX_RE = re.compile("|".join(map(re.escape, _TEX)))


def latex_escape(text) -> str:
    """``text`` with every LaTeX special character (and the arrows, dashes and Greek letters
    the tables use) written so that LaTeX prints it as it is."""
    return _TEX_RE.sub(lambda m: _TEX[m.group()], str(text))
