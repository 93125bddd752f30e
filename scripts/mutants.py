"""The report of a mutation run (make mutants): the kill rate per module and every survivor.

Reads mutmut's results under mutants/ (one .meta file per mutated module), prints a table of the
mutants per status and module with the kill rate, and writes mutants/report.md with the diff of
every mutant that was not killed, so that each can be killed by a new test or explained as
equivalent (docs/testing.md). Exits 1 when the kill rate of any module is below --goal.

usage: python scripts/mutants.py [--goal 0.9]
"""

import argparse
import json
import pathlib
import subprocess
import sys

from mutmut.stats import status_by_exit_code

ROOT = pathlib.Path(__file__).resolve().parents[1]


def results(mutants: pathlib.Path) -> dict:
  """module -> {mutant name: status}."""
  out = {}
  for meta in sorted(mutants.rglob("*.py.meta")):
    module = meta.relative_to(mutants).as_posix()[:-len(".py.meta")].replace("/", ".")
    codes = json.loads(meta.read_text())["exit_code_by_key"]
    out[module] = {k: status_by_exit_code[v] for k, v in codes.items()}
  return out


def diff(name: str) -> str:
  proc = subprocess.run([sys.executable, "-m", "mutmut", "show", name], cwd=ROOT,
                        capture_output=True, text=True)
  return proc.stdout.strip() or proc.stderr.strip()


def main(argv=None) -> int:
  ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  ap.add_argument("--goal", type=float, default=0.9, help="the kill rate each module must reach")
  args = ap.parse_args(argv)
  res = results(ROOT / "mutants")
  if not res:
    print("no mutation results under mutants/: run make mutants", file=sys.stderr)
    return 2
  statuses = sorted({s for r in res.values() for s in r.values()})
  print(f"{'module':<28} " + " ".join(f"{s:>11}" for s in statuses) + "   kill rate")
  short = []
  lines = ["# Mutants not killed\n"]
  for module, r in res.items():
    n = {s: sum(v == s for v in r.values()) for s in statuses}
    tried = sum(c for s, c in n.items() if s not in ("not checked", "skipped"))
    rate = n.get("killed", 0) / tried if tried else float("nan")
    print(f"{module:<28} " + " ".join(f"{n[s]:>11}" for s in statuses) + f"   {rate:9.1%}")
    if not rate >= args.goal:
      short.append(module)
    for name, status in r.items():
      if status not in ("killed", "not checked", "skipped"):
        lines += [f"## {name}: {status}\n", "```diff", diff(name), "```\n"]
  (ROOT / "mutants" / "report.md").write_text("\n".join(lines))
  print(f"survivors and their diffs: {ROOT / 'mutants' / 'report.md'}")
  if short:
    print(f"below the goal of {args.goal:.0%}: {', '.join(short)}", file=sys.stderr)
    return 1
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
