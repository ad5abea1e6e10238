"""``shbmm reports``: the committed reports made again by the code that holds them.

``reports/reports.toml`` lists every committed report with the ``shbmm`` command that makes it;
``shbmm reports regenerate [NAME ...]`` runs them (each in its own process, in the file's
order) and records in ``reports/provenance.json`` the commit, the package's code version
(:func:`shbmm._util.provenance.package_version`) and the fit stages' versions each was made
with, as soon as each is done (a failure keeps the reports before it). ``shbmm reports check
[NAME ...]`` exits 1 when a report was made by other code than the checkout's.
"""

from __future__ import annotations

import datetime as dt
import json
import shlex
import subprocess
import sys
import time
from pathlib import Path

from shbmm._util.validation import check_list, check_str, check_table, fail, load_toml

__all__ = ["add_commands", "check_reports", "load_manifest", "regenerate"]

MANIFEST = Path("reports") / "reports.toml"
PROVENANCE = "provenance.json"


def add_commands(sub) -> None:
    """Register this part's sub-commands on an argparse sub-parser set."""
    rp = sub.add_parser(
        "reports", help="regenerate the committed reports, or check that they belong to the code"
    )
    rp.add_argument("action", choices=("regenerate", "check", "list"), help="what to do")
    rp.add_argument("names", nargs="*", help="reports to take (default: every one)")
    rp.add_argument(
        "--manifest", default=str(MANIFEST), help="the list of reports and their commands"
    )
    rp.set_defaults(func=_cmd_reports)


def load_manifest(path: str | Path = MANIFEST) -> dict[str, list[str]]:
    """Report name -> its ``shbmm`` command's arguments, in the file's order (checked)."""
    doc, _ = load_toml(path)
    check_table(path, "", doc, ("report",), required=("report",))
    out: dict[str, list[str]] = {}
    for i, entry in enumerate(check_list(path, "report", doc["report"], min_len=1)):
        key = f"report[{i}]"
        entry = check_table(path, key, entry, ("name", "command"), required=("name", "command"))
        name = check_str(path, f"{key}.name", entry["name"], what="a report name")
        if name in out:
            fail(path, f"{key}.name", f"{name!r} is listed twice")
        out[name] = shlex.split(check_str(path, f"{key}.command", entry["command"]))
    return out


def _pick(manifest: dict, names, path) -> list[str]:
    for n in names:
        if n not in manifest:
            fail(path, "names", f"no report {n!r}", list(manifest))
    return list(names) or list(manifest)


def _stamp() -> dict:
    from shbmm._util.provenance import git_revision, package_version
    from shbmm.pipeline.fitcache import code_versions

    return {
        "git": git_revision(),
        "package_sha256": package_version(),
        "code_sha256": code_versions(),
    }


def regenerate(names=(), manifest: str | Path = MANIFEST) -> int:
    """Run the commands of ``names`` (default all) and record each one's provenance."""
    from shbmm._util.io import atomic_write

    reports = load_manifest(manifest)
    todo = _pick(reports, names, manifest)
    record = Path(manifest).parent / PROVENANCE
    for name in todo:
        argv = reports[name]
        print(f"reports: {name}: shbmm {shlex.join(argv)}", flush=True)
        t = time.perf_counter()
        code = subprocess.run([sys.executable, "-m", "shbmm", "-q", *argv]).returncode
        if code != 0:
            print(f"reports: {name}: exit status {code}; the reports before it are kept")
            return code
        done = json.loads(record.read_text()) if record.is_file() else {}
        done[name] = {
            "command": f"shbmm {shlex.join(argv)}",
            **_stamp(),
            "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
            "seconds": round(time.perf_counter() - t, 1),
        }
        atomic_write(record, json.dumps(done, indent=1, sort_keys=True) + "\n")
    return 0


def check_reports(names=(), manifest: str | Path = MANIFEST) -> list[str]:
    """The problems of ``names`` (default all): a report never recorded, or made by other code
    than the checkout's (:func:`shbmm._util.provenance.package_version`)."""
    reports = load_manifest(manifest)
    todo = _pick(reports, names, manifest)
    record = Path(manifest).parent / PROVENANCE
    done = json.loads(record.read_text()) if record.is_file() else {}
    from shbmm._util.provenance import package_version

    now = package_version()  # only the code is compared: no git, no fit-stage versions
    problems = []
    for name in todo:
        made = done.get(name)
        if made is None:
            problems.append(f"{name}: not in {record}")
        elif made["package_sha256"] != now:
            problems.append(
                f"{name}: made at {made['git']} by code {made['package_sha256'][:12]}, the "
                f"checkout's is {now[:12]}: `shbmm reports regenerate {name}`"
            )
    return problems


def _cmd_reports(args) -> int:
    if args.action == "list":
        for name, argv in load_manifest(args.manifest).items():
            print(f"{name}: shbmm {shlex.join(argv)}")
        return 0
    if args.action == "regenerate":
        return regenerate(args.names, args.manifest)
    problems = check_reports(args.names, args.manifest)
    for p in problems:
        print(f"shbmm reports check: {p}", file=sys.stderr)
    if not problems:
        print(f"reports: {len(args.names) or 'every'} report(s) made by this checkout's code")
    return 1 if problems else 0
