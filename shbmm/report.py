"""Tables for people: Markdown (and later CSV, LaTeX, HTML) from pandas frames."""

from __future__ import annotations

import pandas as pd

__all__ = ["markdown_table"]


def markdown_table(df: pd.DataFrame, *, floatfmt: str = "{:.3f}", index: bool = True) -> str:
    """A GitHub-flavoured Markdown table of ``df`` (no extra dependency such as tabulate)."""
    frame = df.reset_index() if index else df

    def cell(v) -> str:
        return floatfmt.format(v) if isinstance(v, float) else str(v)

    head = "| " + " | ".join(map(str, frame.columns)) + " |"
    rule = "|" + "|".join("---" for _ in frame.columns) + "|"
    body = ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join([head, rule, *body])
