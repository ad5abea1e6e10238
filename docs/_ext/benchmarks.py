"""Sphinx extension: benchmark pages rendered from committed raw output.

The files under ``docs/benchmarks/`` are what ``shbmm bench ...`` printed, saved verbatim by
``docs/benchmarks/record.sh`` after a header of ``# key: value`` lines (command, date, commit,
load). The directive ::

    .. benchmark-output:: benchmarks/scene.txt
       :raw:

turns one such file into: the header as a field list, the command's plain lines (``machine: ...``,
``median over 3 repeats ...``) as a line block, and every markdown table it printed (``| a | b |``
rows, ``|---|`` separator) as a table. With ``:raw:`` the file itself follows as a literal block,
so the page shows what it was made from. Nothing is typed into the page by hand: regenerate the
file and rebuild.
"""

from __future__ import annotations

from pathlib import Path
from typing import ClassVar

from docutils import nodes
from docutils.parsers.rst import Directive, directives

__all__ = ["parse_output", "setup"]


def _row(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _is_separator(line: str) -> bool:
    cells = _row(line)
    return bool(cells) and all(c and set(c) <= set("-:") for c in cells)


def parse_output(text: str) -> tuple[dict[str, str], list[tuple[str, object]]]:
    """Split a saved benchmark file into its header and its blocks.

    Returns
    -------
    header : dict
        The ``# key: value`` lines at the top, in order.
    blocks : list of (kind, content)
        ``("text", [lines])`` for runs of plain lines, ``("table", [[cells], ...])`` for a
        markdown table (first row the header).
    """
    header: dict[str, str] = {}
    lines = text.splitlines()
    i = 0
    while i < len(lines) and lines[i].startswith("#"):
        key, sep, value = lines[i][1:].partition(":")
        if sep and key.strip():
            header[key.strip()] = value.strip()
        i += 1
    blocks: list[tuple[str, object]] = []
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.lstrip().startswith("|") and _is_separator(nxt):
            rows = [_row(line)]
            i += 2
            while i < len(lines) and lines[i].lstrip().startswith("|"):
                rows.append(_row(lines[i]))
                i += 1
            width = max(len(r) for r in rows)
            blocks.append(("table", [r + [""] * (width - len(r)) for r in rows]))
            continue
        text_lines = []
        while i < len(lines) and lines[i].strip() and not lines[i].lstrip().startswith("|"):
            text_lines.append(lines[i].rstrip())
            i += 1
        if text_lines:
            blocks.append(("text", text_lines))
        elif i < len(lines):  # a stray table row without a separator: keep it as text
            blocks.append(("text", [lines[i].rstrip()]))
            i += 1
    return header, blocks


def _table(rows: list[list[str]]) -> nodes.table:
    width = len(rows[0])
    table = nodes.table(classes=["benchmark-table"])
    group = nodes.tgroup(cols=width)
    table += group
    for _ in range(width):
        group += nodes.colspec(colwidth=1)
    head, body = nodes.thead(), nodes.tbody()
    for k, cells in enumerate(rows):
        row = nodes.row()
        for cell in cells:
            entry = nodes.entry()
            entry += nodes.paragraph(text=cell)
            row += entry
        (head if k == 0 else body).append(row)
    group += head
    group += body
    return table


class BenchmarkOutput(Directive):
    """``.. benchmark-output:: PATH`` (relative to the page, or absolute from the docs root)."""

    required_arguments = 1
    option_spec: ClassVar[dict] = {"raw": directives.flag}

    def run(self):
        env = self.state.document.settings.env
        rel, path = env.relfn2path(self.arguments[0])
        env.note_dependency(rel)
        try:
            text = Path(path).read_text(encoding="utf-8")
        except OSError as e:
            raise self.error(f"benchmark-output: cannot read {self.arguments[0]}: {e}") from e
        header, blocks = parse_output(text)
        out: list[nodes.Node] = []
        if header:
            fields = nodes.field_list()
            for key, value in header.items():
                field = nodes.field()
                field += nodes.field_name(text=key)
                body = nodes.field_body()
                para = nodes.paragraph()
                # commands verbatim: a literal is left alone by smart quotes (-- stays --)
                para += nodes.literal(value, value) if "command" in key else nodes.Text(value)
                body += para
                field += body
                fields += field
            out.append(fields)
        for kind, content in blocks:
            if kind == "table":
                out.append(_table(content))
            else:
                block = nodes.line_block()
                for line in content:
                    block += nodes.line(text=line)
                out.append(block)
        if "raw" in self.options:
            literal = nodes.literal_block(text, text)
            literal["language"] = "text"
            container = nodes.container(classes=["benchmark-raw"])
            container += nodes.rubric(text=f"Raw file: {self.arguments[0]}")
            container += literal
            out.append(container)
        return out


def setup(app):
    app.add_directive("benchmark-output", BenchmarkOutput)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
