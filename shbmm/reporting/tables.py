"""Tables as text: Markdown (GitHub-flavoured, no extra dependency), LaTeX-escaped cells and a
LaTeX ``table`` float (booktabs rules, caption, label, shrunk to the line width), shared by every
report and study."""

from __future__ import annotations

import re
from collections.abc import Callable

import pandas as pd

__all__ = ["LATEX_PACKAGES", "latex_escape", "latex_table", "markdown_table"]

#: The packages a :func:`latex_table` needs in the document's preamble.
LATEX_PACKAGES = r"\usepackage{booktabs,graphicx}"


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


def _stacked(lines: list[str]) -> str:
    """One cell of several lines, each escaped: a nested one-column tabular (no package)."""
    if len(lines) == 1:
        return latex_escape(lines[0])
    # '{}' after '\\': a line starting with '[' would be read as the row skip's argument
    body = r"\\{}".join(latex_escape(x) for x in lines)
    return rf"\begin{{tabular}}[t]{{@{{}}c@{{}}}}{body}\end{{tabular}}"


def latex_table(
    df: pd.DataFrame,
    *,
    caption: str,
    label: str,
    comment: str = "",
    index_name: str | None = None,
    lines: Callable[[str], list[str]] | None = None,
    max_columns: int | None = None,
) -> str:
    """``df`` as a LaTeX ``table`` float that fits the page: booktabs rules, a caption, a
    label, the columns split over several tabulars when many, each shrunk to the line width
    (``\\resizebox``) only when still wider.

    A bare ``tabular`` with ``\\hline`` had no caption to cite and ran off the page; a float
    with a label is what a paper can ``\\input`` and ``\\ref``.

    Parameters
    ----------
    df : pandas.DataFrame
        One row per index entry (the first column), its columns the other ones.
    caption : str
        Plain text, escaped here.
    label : str
        ``\\label`` key (e.g. ``tab:table1``), written as it is: letters, digits, ``:_-.``.
    comment : str
        First ``%`` comment lines (escaping not needed), before the line naming
        :data:`LATEX_PACKAGES`.
    index_name : str, optional
        Header of the index column (default ``df.index.name`` or nothing).
    lines : callable, optional
        Splits a header or a cell's text into the lines it is set on (narrower columns);
        default one line.
    max_columns : int, optional
        At most this many columns besides the index per tabular: more are split into parts
        of near-equal width, one under the other, each repeating the index (default: one
        tabular).

    Returns
    -------
    str
        The float, ending with a newline.
    """
    if not re.fullmatch(r"[A-Za-z0-9:_.\-]+", label):
        raise ValueError(f"latex_table: label: expected letters, digits and ':_-.', got {label!r}")
    split = lines or (lambda text: [text])
    cell = lambda v: _stacked(split(str(v)))  # noqa: E731
    n = len(df.columns)
    parts = 1 if not max_columns or n <= max_columns else -(-n // max_columns)
    size = max(1, -(-n // parts))
    index = latex_escape(index_name if index_name is not None else df.index.name or "")
    notes = [f"% {' '.join(line.split())}" for line in comment.splitlines() if line.strip()]
    out = [
        *notes,
        f"% needs {LATEX_PACKAGES} in the preamble",
        r"\begin{table}[htbp]",
        r"\centering",
        rf"\caption{{{latex_escape(' '.join(caption.split()))}}}",
        rf"\label{{{label}}}",
    ]
    for start in range(0, max(n, 1), size):
        part = df.iloc[:, start : start + size]
        tall = any(len(split(str(v))) > 1 for v in part.to_numpy().ravel())
        rows = [
            " & ".join([latex_escape(i), *map(cell, r)]) + r" \\"
            for i, r in zip(part.index, part.to_numpy(), strict=True)
        ]
        if tall:  # cells of several lines: space between the rows, so each reads as one
            rows = [
                row + ("\n\\addlinespace" if k < len(rows) - 1 else "")
                for k, row in enumerate(rows)
            ]
        out += [r"\par\medskip"] if start else []
        out += [
            # shrink only: \width is the tabular's natural width in \resizebox's arguments
            r"\resizebox{\ifdim\width>\linewidth\linewidth\else\width\fi}{!}{%",
            rf"\begin{{tabular}}{{l{'c' * part.shape[1]}}}",
            r"\toprule",
            " & ".join([index, *map(cell, part.columns)]) + r" \\",
            r"\midrule",
            *rows,
            r"\bottomrule",
            r"\end{tabular}%",
            "}",
        ]
    return "\n".join([*out, r"\end{table}"]) + "\n"
