"""MkDocs hook: docs/results.md, generated at every build from the kept benchmark outputs.

A page holding ``<!-- results -->`` gets, for every kept output (``benchmarks/*.out.txt`` and
``benchmarks/**/*.json``), its current table(s) and a table of what the output itself records of
the run: the command, the commit, the machine (cores, CPU model), the load and the CPU time the
hypervisor stole. Nothing is typed here but how to find the runs in an old output; a figure the
output does not record is said to be "not recorded".

How the runs of an output are found:

- a run a benchmark wrote with ``benchmarks/_header.py`` starts at its ``# run: {...}`` line and
  ends at the next; the newest of each command is current, every other run is an earlier one;
- an output from before those headers is split at the lines :data:`LEGACY` gives for it (or is
  one run as a whole); the current run is the last (or the newest dated) of those the entry
  names current, one per distinct key where the entry gives a key;
- a JSON output of ``fleet-sim encounters`` is one run, tabulated by :func:`_encounters`.

Earlier runs are summarised (how many, their commits and dates where recorded), not shown: the
file keeps them. An output this hook cannot read fails the build (:class:`ResultsError`), and
``tests/docs/test_results.py`` checks that every kept output is on the page.
"""

from __future__ import annotations

import json
import re
import sys
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
MARKER = "<!-- results -->"
HEADER = "# run: "
FOOTER = "# run end: "
NOT_RECORDED = "not recorded"


class ResultsError(Exception):
    """A kept output this hook cannot read; the message names the file and what to do."""


@dataclass(frozen=True)
class Legacy:
    """How to find the runs of an output kept before the run headers."""

    #: A line that starts a run (the lines before the first belong to the file's preamble).
    starts: str
    #: Only runs whose first line matches this may be current (default: every run).
    current: str | None = None
    #: One current run per distinct value of this pattern's first group on the run's first
    #: line (the runs it does not match form one more group).
    key: str | None = None
    #: Keys of JSON lines left out of the tables (their values are long and not results).
    omit: tuple[str, ...] = ()


#: The outputs kept before ``benchmarks/_header.py``, by file name. An output not named here
#: and without run headers is one run as a whole.
LEGACY: dict[str, Legacy] = {
    "airframe_margins.out.txt": Legacy(r"^## ", current=r"^## \S*python ", key=r"^## (.*)$"),
    "bench_adsb.out.txt": Legacy(r"^# (Batch \d|Reference flights)", current=r"^# Batch"),
    "bench_encounters.out.txt": Legacy(r"^\$ ", key=r"--model (\S+)"),
    "bench_fleet.out.txt": Legacy(r"^# (?!run \d)(?!\(|vehicles per)\S",
                                  key=r"(bench_fleet_cpu)\.py"),
    "bench_overload.out.txt": Legacy(r"^# \S*bench_overload\.py", current=r".*in its first form"),
    "bench_postprocess.out.txt": Legacy(r"^# \d{4}-\d\d-\d\d \d\d:\d\d, "),
    "bench_px4_cpu.out.txt": Legacy(r"^\$ ", key=r"bench_px4_cpu\.py (idle|flight \S+)"),
    "bench_px4_flights.out.txt": Legacy(r"^# ", current=r"^# bench_px4_flights"),
    "bench_vs_orca.out.txt": Legacy(r"^# .*bench_vs_orca\.py",
                                    key=r"(bench_vs_orca\.py(?: --[\w-]+)*)"),
    "px4_setpoint_law.out.txt": Legacy(r"^\$ ", key=r"px4_setpoint_law\.py (\w+)"),
    "px4_step_response.out.txt": Legacy(r"^# \d{4}-\d\d-\d\d \d\d:\d\d:\d\d ",
                                        key=r"--backend (\S+)", omit=("params",)),
}

_COMMAND = re.compile(r"((?:PYTHONPATH=\S+ )?(?:flock \S+ )?(?:\S*python\S* )?"
                      r"(?:\S*benchmarks/\S+\.py|fleet-sim \w+)(?: [^,;(#:\n]*[^,;(#:\s])?)")
_COMMIT = re.compile(r"\b(?:commit|at|on|main|after|code|batch \d+:|Batch \d+:)\s+"
                     r"([0-9a-f]{7,40}(?:\.\.[0-9a-f]{7,40})?)\b")
_COMMIT_LEAD = re.compile(r"^#\s+([0-9a-f]{7,40})\b")
_DATE = re.compile(r"(\d{4}-\d\d-\d\d[ T]\d\d:\d\d(?::\d\d)?Z?)|"
                   r"(\w{3} \w{3} +\d+ \d\d:\d\d:\d\d UTC \d{4})")
_CORES = re.compile(r"(\d+)[- ]core")
_CPU = re.compile(r"(AMD EPYC[\w .-]*|Intel\(R\)[^,;)]*|Intel Xeon[^,;)]*)")
_STEAL = re.compile(r"(?:steal|stolen)[ \t]*:?[ \t]*(\d+(?:\.\d+)?(?:-\d+(?:\.\d+)?)?)[ \t]*%|"
                    r"(\d+(?:\.\d+)?(?:-\d+(?:\.\d+)?)?) % (?:of the CPU )?st")
_LOAD = re.compile(r"load(?: average)?s?:?\s*(\d+(?:\.\d+)?(?:(?:,? |-)\d+(?:\.\d+)?)*)")


@dataclass
class RunText:
    """One run of an output: its lines in file order (the comment lines right above the line
    that starts it included), that line's index, and what the run records of itself."""

    lines: list[str]
    start: int = 0
    header: dict[str, Any] | None = None
    footer: dict[str, Any] = field(default_factory=dict)

    @property
    def first(self) -> str:
        """The line that starts the run."""
        return self.lines[self.start] if self.lines else ""

    @property
    def head(self) -> str:
        """The run's own account of itself: the comment lines above and at its start, and the
        two lines after (where an old output put the date, the load or the commit)."""
        return "\n".join(self.lines[:self.start + 3])


@dataclass
class Section:
    """One current table of the page: what it was run as, and its lines."""

    title: str
    facts: dict[str, str]
    body: list[str]
    omit: tuple[str, ...] = ()


@dataclass
class Output:
    """One kept output as the page shows it."""

    path: str
    sections: list[Section]
    earlier: list[RunText]


def _recorded(pattern: re.Pattern[str], text: str, group: int = 1, first: str = "") -> str | None:
    """The pattern's group in ``first`` (a run's own first line) if there, else in ``text``;
    group 0: the first group that matched."""
    m = pattern.search(first) or pattern.search(text)
    if m is None:
        return None
    return next((g for g in m.groups() if g), None) if group == 0 else m.group(group)


def _date(text: str) -> datetime | None:
    m = _DATE.search(text)
    if m is None:
        return None
    if m.group(1):
        return datetime.fromisoformat(m.group(1).rstrip("Z").replace(" ", "T"))
    return datetime.strptime(re.sub(" +", " ", m.group(2)), "%a %b %d %H:%M:%S UTC %Y")


def _legacy_facts(run: RunText, preamble: str) -> dict[str, str]:
    """What an old output says of a run: from the run's own comment lines at its start, the
    machine also from the file's preamble."""
    own, first = run.head, run.first
    both = own + "\n" + preamble
    command = _recorded(_COMMAND, own, first=first)
    commit = (_recorded(_COMMIT, own, first=first) or _recorded(_COMMIT_LEAD, first)
              or _recorded(_COMMIT_LEAD, own))
    date = _DATE.search(first) or _DATE.search(own)
    cores, cpu = _recorded(_CORES, both, first=first), _recorded(_CPU, both, first=first)
    steals = sorted({float(x) for m in _STEAL.finditer("\n".join(run.lines))
                     for x in next(g for g in m.groups() if g).split("-")})
    steal = (None if not steals else f"{steals[0]:g}" if len(steals) == 1
             else f"{steals[0]:g}-{steals[-1]:g}")
    load = _recorded(_LOAD, own, first=first)
    return {
        "command": f"`{command}`" if command else NOT_RECORDED,
        "commit": f"`{commit}`" if commit else NOT_RECORDED,
        "when": date.group(0) if date else NOT_RECORDED,
        "machine": ", ".join(x for x in (f"{cores} cores" if cores else None, cpu) if x)
                   or NOT_RECORDED,
        "load": load or NOT_RECORDED,
        "CPU stolen": f"{steal} % (as printed in the run: the range of its lines)" if steal
                      else NOT_RECORDED,
    }


def _headed_facts(run: RunText) -> dict[str, str]:
    h, f = run.header or {}, run.footer
    commit = f"`{h['commit']}`" if h.get("commit") else None
    if commit and h.get("dirty"):
        commit += " with uncommitted changes in the tree"
    machine = ", ".join(x for x in (f"{h['cores']} cores" if h.get("cores") else None,
                                     h.get("cpu")) if x) or NOT_RECORDED
    load = h.get("load")
    steal = f.get("steal_pct")
    return {
        "command": f"`{h['command']}`" if h.get("command") else NOT_RECORDED,
        "commit": commit or NOT_RECORDED,
        "when": h.get("utc") or NOT_RECORDED,
        "machine": machine,
        "load": " ".join(str(x) for x in load) if load else NOT_RECORDED,
        "CPU stolen": (f"{steal} % over the run ({f.get('wall_s')} s)" if steal is not None
                       else NOT_RECORDED + (" (no run end line)" if not f else "")),
    }


def _split(lines: list[str], starts: re.Pattern[str]) -> tuple[list[str], list[RunText]]:
    """The preamble and the runs; comment lines right before a run's first line are its own."""
    preamble: list[str] = []
    runs: list[RunText] = []
    for line in lines:
        if starts.search(line):
            carried: list[str] = []
            into = runs[-1].lines if runs else preamble
            while runs and into[-1].startswith("#") and not starts.search(into[-1]) and (
                    len(into) > runs[-1].start + 1):
                carried.insert(0, into.pop())
            runs.append(RunText([*carried, line], start=len(carried)))
        elif runs:
            runs[-1].lines.append(line)
        else:
            preamble.append(line)
    return preamble, runs


def _newest(runs: list[RunText], when: Any) -> RunText:
    """The newest by date where every run is dated, else the last in the file."""
    dates = [when(r) for r in runs]
    if all(d is not None for d in dates):
        return max(zip(dates, range(len(runs)), runs, strict=True))[2]
    return runs[-1]


def _headed(path: str, lines: list[str]) -> Output:
    preamble, runs = _split(lines, re.compile("^" + re.escape(HEADER)))
    for run in runs:
        try:
            run.header = json.loads(run.first[len(HEADER):])
        except json.JSONDecodeError as exc:
            raise ResultsError(f"{path}: its run header is not JSON ({exc}): {run.first[:120]}; "
                               f"write it with benchmarks/_header.py") from exc
        if not isinstance(run.header, dict) or "command" not in run.header:
            raise ResultsError(f"{path}: a run header without a command: {run.first[:120]}")
        for line in run.lines:
            if line.startswith(FOOTER):
                try:
                    run.footer = json.loads(line[len(FOOTER):])
                except json.JSONDecodeError as exc:
                    raise ResultsError(f"{path}: its run end line is not JSON ({exc})") from exc
    by_command: dict[str, list[RunText]] = {}
    for run in runs:
        by_command.setdefault(str((run.header or {})["command"]), []).append(run)
    current = [_newest(group, lambda r: (r.header or {}).get("utc")) for group in
               by_command.values()]
    entry = LEGACY.get(Path(path).name)
    sections = [Section(str((r.header or {})["command"]), _headed_facts(r),
                        [x for i, x in enumerate(r.lines)
                         if i != r.start and not x.startswith(FOOTER)],
                        entry.omit if entry else ()) for r in current]
    earlier = [r for r in runs if r not in current]
    if any(x.strip() for x in preamble):
        earlier.insert(0, RunText(preamble))
    return Output(path, sections, earlier)


def _legacy(path: str, lines: list[str]) -> Output:
    entry = LEGACY.get(Path(path).name)
    if entry is None:
        run = RunText(lines)
        return Output(path, [Section(Path(path).name, _legacy_facts(run, ""), lines)], [])
    preamble, runs = _split(lines, re.compile(entry.starts))
    if not runs:
        raise ResultsError(f"{path}: no line starts a run (LEGACY's pattern {entry.starts!r} "
                           f"in docs/hooks/results.py); fix the pattern, or write new runs "
                           f"with benchmarks/_header.py")
    candidates = [r for r in runs if entry.current is None or re.search(entry.current, r.first)]
    if not candidates:
        raise ResultsError(f"{path}: no run is current (LEGACY's pattern {entry.current!r}); "
                           f"fix the pattern in docs/hooks/results.py")
    groups: dict[str, list[RunText]] = {}
    for run in candidates:
        m = re.search(entry.key, run.first) if entry.key else None
        key = m.group(1).strip() if m and m.group(1) else ""
        groups.setdefault(key or Path(path).name.replace(".out.txt", ".py"), []).append(run)
    text = "\n".join(preamble)
    current = {key: _newest(group, lambda r: _date(r.head)) for key, group in groups.items()}
    sections = [Section(key, _legacy_facts(run, text), run.lines, entry.omit)
                for key, run in current.items()]
    chosen = list(current.values())
    return Output(path, sections, [r for r in runs if r not in chosen])


def _encounters(path: str, data: dict[str, Any]) -> Output:
    """``fleet-sim encounters``' JSON: its rates per set and per system."""
    try:
        rows = ["| set | flown | flights | NMAC | NMAC rate [95 % CI] | collisions | collision "
                "rate [95 % CI] |", "|---|---|---|---|---|---|---|"]
        for set_name, block in (("all", data["all"]), ("cooperative", data["cooperative_only"])):
            for system, stats in block.items():
                if not isinstance(stats, dict) or "nmac" not in stats:
                    continue
                n, c = stats["nmac"], stats["collision"]
                rows.append(f"| {set_name} | {system} | {n['trials']} | {n['events']} | "
                            f"{n['rate']:.2e} [{n['ci95'][0]:.1e}, {n['ci95'][1]:.1e}] | "
                            f"{c['events']} | {c['rate']:.2e} [{c['ci95'][0]:.1e}, "
                            f"{c['ci95'][1]:.1e}] |")
        model = data["model"]["name"]
        facts = {
            "command": f"{NOT_RECORDED} (model `{model}`, seed {data['seed']}, count "
                       f"{data['count']}, {data['workers']} workers)",
            "commit": NOT_RECORDED, "when": NOT_RECORDED, "machine": NOT_RECORDED,
            "load": NOT_RECORDED, "CPU stolen": NOT_RECORDED,
            "wall": f"{data['wall_s']:.0f} s, {data['encounters_per_s']:.1f} encounters/s",
        }
    except (KeyError, TypeError, IndexError, ValueError) as exc:
        raise ResultsError(f"{path}: not the JSON of fleet-sim encounters ({exc!r}); teach "
                           f"docs/hooks/results.py its form") from exc
    return Output(path, [Section(f"model {model}", facts, rows)], [])


def read_output(root: Path, file: Path) -> Output:
    """One kept output, or :class:`ResultsError` saying why it cannot be read."""
    path = file.relative_to(root).as_posix()
    text = file.read_text()
    if file.suffix == ".json":
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ResultsError(f"{path}: not JSON ({exc})") from exc
        if not isinstance(data, dict) or "model" not in data:
            raise ResultsError(f"{path}: a JSON output of an unknown form; teach "
                               f"docs/hooks/results.py to read it")
        return _encounters(path, data)
    lines = text.rstrip("\n").splitlines()
    if not any(x.strip() and not x.startswith("#") for x in lines):
        raise ResultsError(f"{path}: holds no result lines")
    if any(x.startswith(HEADER) for x in lines):
        return _headed(path, lines)
    return _legacy(path, lines)


def kept_outputs(root: Path) -> list[Path]:
    bench = root / "benchmarks"
    return sorted([*bench.glob("*.out.txt"), *bench.glob("**/*.json")])


def _flatten(prefix: str, value: Any, omit: tuple[str, ...], into: dict[str, str]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            if k not in omit:
                _flatten(f"{prefix}.{k}" if prefix else str(k), v, omit, into)
    else:
        into[prefix] = json.dumps(value) if isinstance(value, (list, str)) else str(value)


def _json_table(path: str, lines: list[str], omit: tuple[str, ...]) -> list[str]:
    """JSON lines as one table, a column per line (transposed: their keys are many)."""
    columns: list[dict[str, str]] = []
    for line in lines:
        try:
            value = json.loads(line)
        except json.JSONDecodeError as exc:
            raise ResultsError(f"{path}: a JSON line that does not decode ({exc}): "
                               f"{line[:120]}") from exc
        flat: dict[str, str] = {}
        _flatten("", value, omit, flat)
        columns.append(flat)
    keys = list(dict.fromkeys(k for c in columns for k in c))
    rows = ["| | " + " | ".join(f"line {i + 1}" for i in range(len(columns))) + " |",
            "|---" * (len(columns) + 1) + "|"]
    for k in keys:
        cells = [c.get(k, "").replace("|", "&#124;") for c in columns]
        rows.append(f"| `{k}` | " + " | ".join(cells) + " |")
    return rows


def _is_json_line(line: str) -> bool:
    s = line.strip()
    return s.startswith("{") and s.endswith("}")


def _body(path: str, section: Section) -> list[str]:
    """The run's lines: text as it was printed, JSON lines as a table."""
    if section.body and section.body[0].startswith("|"):
        return [*section.body, ""]
    out: list[str] = []
    block: list[str] = []
    kind = ""

    def flush() -> None:
        while block and not block[-1].strip():
            block.pop()
        if block:
            out.extend((_json_table(path, block, section.omit) if kind == "json"
                        else ["```text", *block, "```"]) + [""])
        block.clear()

    for line in section.body:
        this = "json" if _is_json_line(line) else "text"
        if not line.strip() and kind == "text":
            block.append(line)
            continue
        if this != kind:
            flush()
            kind = this
        if line.strip():
            block.append(line)
    flush()
    return out


def _facts_table(facts: dict[str, str]) -> list[str]:
    rows = ["| recorded | |", "|---|---|"]
    rows += [f"| {k} | {v.replace('|', '&#124;')} |" for k, v in facts.items()]
    return rows


def _earlier(runs: list[RunText]) -> str:
    if not runs:
        return "Earlier runs in the file: none."
    def commit(r: RunText) -> str | None:
        return (r.header or {}).get("commit") or _recorded(_COMMIT, r.head)

    def date(r: RunText) -> datetime | None:
        utc = (r.header or {}).get("utc")
        return datetime.fromisoformat(utc.rstrip("Z")) if utc else _date(r.head)

    commits = sorted({c for r in runs for c in [commit(r)] if c})
    dates = sorted({d.strftime("%Y-%m-%d %H:%M") for r in runs for d in [date(r)] if d})
    said = f"Earlier runs kept in the file, not shown: {len(runs)}"
    if commits:
        said += "; their commits " + ", ".join(f"`{c}`" for c in commits)
    if dates:
        said += f"; dated {dates[0]} to {dates[-1]}" if len(dates) > 1 else f"; dated {dates[0]}"
    return said + "."


def anchor(path: str) -> str:
    """The page's anchor of an output: ``benchmarks/encounters/pairwise/encounters.json`` is
    ``#encounters-pairwise-encounters-json``, ``benchmarks/bench_fleet.out.txt`` ``#bench-fleet``."""
    name = path.removeprefix("benchmarks/").removesuffix(".out.txt")
    return re.sub(r"[^a-z0-9]+", "-", name.lower()).strip("-")


def render(root: Path = ROOT) -> str:
    """The page's generated part: every kept output, its current tables, its earlier runs."""
    parts: list[str] = []
    for file in kept_outputs(root):
        out = read_output(root, file)
        parts += [f"## `{out.path}` {{#{anchor(out.path)}}}", ""]
        for section in out.sections:
            if len(out.sections) > 1:
                parts += [f"### {section.title}", ""]
            parts += _facts_table(section.facts) + [""] + _body(out.path, section)
        parts += [_earlier(out.earlier), ""]
    return "\n".join(parts)


def on_page_markdown(markdown: str, **_: Any) -> str:
    if MARKER not in markdown:
        return markdown
    try:
        return markdown.replace(MARKER, render())
    except ResultsError as exc:
        from mkdocs.exceptions import PluginError
        raise PluginError(f"results: {exc}") from exc


if __name__ == "__main__":
    sys.stdout.write(render())
