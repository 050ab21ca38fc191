"""Run every benchmark in bench/ and print its tables (Markdown).

Each ``bench/bench_*.py`` module has ``run() -> list[dict]`` (rows of one table, titled by
the module's ``TITLE``) or ``run() -> dict[str, list[dict]]`` (several tables by title).
``python bench/run.py [NAME ...]`` runs all or the named ones (``capture``, ``cli``, ...);
``--out FILE`` also writes the tables to FILE. The figures for BENCHMARKS.md come from here.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))


def machine() -> str:
    """One line naming the machine the figures come from."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.system()}"


def table(title: str, rows: list[dict]) -> str:
    """Format rows (dicts with the same keys) as a Markdown table."""
    if not rows:
        return f"### {title}\n\n(no rows)\n"
    cols = list(dict.fromkeys(k for r in rows for k in r))

    def fmt(v):
        if isinstance(v, float):
            return f"{v:.4g}" if abs(v) < 1e5 else f"{v:.0f}"
        return str(v)

    lines = [f"### {title}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("names", nargs="*", help="benchmarks to run (default: all)")
    ap.add_argument("--out", type=Path, help="also write the tables here")
    args = ap.parse_args(argv)
    files = sorted(HERE.glob("bench_*.py"))
    if args.names:
        wanted = {n.replace("-", "_") for n in args.names}  # "face-tracking" names bench_face_tracking.py
        files = [f for f in files if f.stem.removeprefix("bench_") in wanted]
        if not files:
            print(f"bench: no benchmark named {args.names}", file=sys.stderr)
            return 2
    out = [f"Machine: {machine()}; {time.strftime('%Y-%m-%d')}\n"]
    print(out[0])
    for f in files:
        mod = load(f)
        t0 = time.perf_counter()
        res = mod.run()
        tables = res if isinstance(res, dict) else {getattr(mod, "TITLE", f.stem): res}
        for title, rows in tables.items():
            text = table(title, rows)
            print(text, flush=True)
            out.append(text)
        print(f"({f.name}: {time.perf_counter() - t0:.1f} s)\n", flush=True)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text("\n".join(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
