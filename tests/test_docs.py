"""Citations of a section and relative links in the docs point at something that exists.

A citation names a file and a heading of it in double quotes, as the code and the pages write
them: `BENCHMARKS.md, "Some heading"`, `README, "Some heading"`, `(README "Some heading")`,
`docs/calibration.md, "Some heading"`, or, inside a markdown page, `"Some heading" (below)`;
one in single quotes is refused, since a heading's apostrophe would end it. The
heading must be one of the cited file's headings, word for word (backticks aside), or that
heading without a trailing parenthesis: "The shelf experiment on MJX" cites "The shelf experiment
on MJX (one NVIDIA H100, 16 host cores)". A link `[text](path#anchor)` in a page must point at
a file that exists and, with an anchor, at a heading of that page.
"""

from __future__ import annotations

import json
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PAGES = ["README.md", "BENCHMARKS.md", "docs/*.md"]
CITING = PAGES + ["Makefile", "mjx_reflex/**/*.py", "mjx_reflex/sim/assets/*.xml",
                  "sweeps/**/*.toml", "scripts/*.sh"]

# A file (README, with or without .md, or any path ending in .md), then a comma or a space and an
# optional opening parenthesis, then the heading in double quotes.
CITATION = re.compile(r'(?<![\w/.-])(?P<file>README(?:\.md)?|[\w./-]+\.md)(?:,\s*|\s+)\(?'
                      r'"(?P<heading>[^"\n]+)"')
# The same in single quotes, which a heading's apostrophe would cut short: refused.
SINGLE_QUOTED = re.compile(r"(?<![\w/.-])(?:README(?:\.md)?|[\w./-]+\.md)(?:,\s*|\s+)\(?'")
# A heading of the same page, cited from a markdown page as "Heading" (below) or (above).
SAME_PAGE = re.compile(r'"(?P<heading>[^"\n]+)"\s+\((?:below|above)\)')
LINK = re.compile(r"!?\[(?P<text>[^\]]*)\]\((?P<target>[^)\s]+)\)")
FENCE = re.compile(r"^```.*?^```[^\n]*$", re.S | re.M)
HEADING = re.compile(r"^#{1,6}[ \t]+(?P<text>.+?)[ \t#]*$", re.M)


def _files(patterns):
  out = []
  for pattern in patterns:
    out += sorted(p for p in ROOT.glob(pattern) if p.is_file() and ".venv" not in p.parts)
  return out


def _name(path: pathlib.Path) -> str:
  return str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else path.name


def _flat(text: str) -> str:
  """The text with each line break, its indentation and a leading comment marker made one
  space, so that a citation wrapped over two lines of a docstring or comment reads whole."""
  return re.sub(r"[ \t]*\n[ \t]*(?:#+[ \t]*)?", " ", text)


def headings(path: pathlib.Path) -> list[str]:
  """The page's headings, as written, outside fenced code."""
  text = FENCE.sub("", path.read_text())
  return [m.group("text").strip() for m in HEADING.finditer(text)]


def _plain(heading: str) -> str:
  return heading.replace("`", "").strip()


def heading_matches(cited: str, page_headings: list[str]) -> bool:
  cited = _plain(cited)
  for h in map(_plain, page_headings):
    if cited == h or cited == re.sub(r"\s*\([^()]*\)$", "", h):
      return True
  return False


def slugs(page_headings: list[str]) -> set[str]:
  """GitHub's anchors of a page's headings: lower case, punctuation dropped, spaces to hyphens,
  a repeated anchor numbered -1, -2, ..."""
  seen, out = {}, set()
  for h in page_headings:
    base = re.sub(r"[^\w\- ]", "", _plain(h).lower()).replace(" ", "-")
    n = seen.get(base, 0)
    seen[base] = n + 1
    out.add(base if n == 0 else f"{base}-{n}")
  return out


def resolve(name: str, citing: pathlib.Path) -> pathlib.Path | None:
  """The cited file: README is README.md at the root; a path is taken from the citing file's
  folder, then from the root."""
  if name == "README":  # the project's front page, wherever it is cited from
    return ROOT / "README.md"
  for base in (citing.parent, ROOT):
    p = (base / name).resolve()
    if p.is_file():
      return p
  return None


def citations(path: pathlib.Path) -> list[tuple[str, str]]:
  """(file, heading) of every citation in one file."""
  text = _flat(path.read_text())
  found = [(m.group("file"), m.group("heading")) for m in CITATION.finditer(text)]
  if path.suffix == ".md":
    found += [(path.name, m.group("heading")) for m in SAME_PAGE.finditer(text)]
  return found


def broken_citations(path: pathlib.Path) -> list[str]:
  out = [f"{_name(path)}: {m.group(0)}...: cite a heading in double quotes"
         for m in SINGLE_QUOTED.finditer(_flat(path.read_text()))]
  for name, heading in citations(path):
    target = resolve(name, path)
    if target is None:
      out.append(f'{_name(path)}: {name}, "{heading}": no such file')
    elif not heading_matches(heading, headings(target)):
      out.append(f'{_name(path)}: {name}, "{heading}": no such heading in '
                 f"{_name(target)}")
  return out


def links(path: pathlib.Path, text: str | None = None) -> list[str]:
  """Every link target of a page (or of ``text`` read as that page), outside fenced code and
  code spans."""
  text = FENCE.sub("", path.read_text() if text is None else text)
  text = re.sub(r"`[^`\n]*`", "", text)
  return [m.group("target") for m in LINK.finditer(text)]


def broken_links(path: pathlib.Path, text: str | None = None) -> list[str]:
  out = []
  for target in links(path, text):
    if re.match(r"[a-z][a-z0-9+.-]*:", target):  # https:, mailto:
      continue
    file, _, anchor = target.partition("#")
    dest = (path.parent / file).resolve() if file else path
    where = f"{_name(path)}: ({target})"
    if not dest.exists():
      out.append(f"{where}: no such file")
    elif anchor and (dest.suffix != ".md" or anchor not in slugs(headings(dest))):
      out.append(f"{where}: no heading with the anchor #{anchor}")
  return out


def test_the_files_that_cite_exist_and_cite_something():
  files = _files(CITING)
  assert {"README.md", "BENCHMARKS.md", "Makefile", "scene.py", "calibration.md",
          "reference.md"} <= {p.name for p in files}
  found = [(p, c) for p in files for c in citations(p)]
  # the extraction finds the citations known to be there, wrapped lines included
  assert (ROOT / "mjx_reflex/sim/scene.py",
          ("BENCHMARKS.md", "Run-to-run, batch-shape and engine variation")) in found
  assert (ROOT / "mjx_reflex/sim/scene.py",
          ("docs/modelling.md", "Where the numbers come from")) in found
  assert (ROOT / "Makefile", ("docs/calibration.md", "The sensitivity study")) in found
  assert len(found) >= 15


def test_every_cited_section_exists():
  broken = [b for p in _files(CITING) for b in broken_citations(p)]
  assert not broken, "\n".join(broken)


def test_every_relative_link_points_at_a_file_and_heading():
  pages = _files(PAGES)
  assert len([p for p in pages if p.parent.name == "docs"]) >= 5
  assert sum(len(links(p)) for p in pages) >= 20
  broken = [b for p in pages for b in broken_links(p)]
  assert not broken, "\n".join(broken)


def test_the_readme_links_every_docs_page():
  readme = set(links(ROOT / "README.md"))
  for page in (ROOT / "docs").glob("*.md"):
    assert any(t.partition("#")[0] == f"docs/{page.name}" for t in readme), page.name


@pytest.mark.parametrize("text, broken", [
    # the citation the engines' section had before BENCHMARKS.md was reorganised
    ('agree on the checked cells (BENCHMARKS.md, "Two engines").', True),
    ('cells (BENCHMARKS.md, "Run-to-run, batch-shape and engine\n      variation").', False),
    # a typo in the heading, in the file, a heading of another file
    ('cells (BENCHMARKS.md, "Run-to-run, batch shape and engine variation").', True),
    ('(BENCHMARK.md, "Run-to-run, batch-shape and engine variation")', True),
    ('(docs/calibration.md, "Clearing a shelf")', True),
    ('# comment (docs/objects-and-shelf.md,\n# "Clearing a shelf")', False),
    ('(README "Calibration")', True),
    ('(README, "The experiments")', False),
    ('(BENCHMARKS.md, "The shelf experiment on MJX")', False),
    ('(BENCHMARKS.md, "The shelf experiment on MJX (one NVIDIA H100)")', True),
    ('see the README, "The palm-side border"', True),
    ('see docs/calibration.md, "The palm-side border"', False),
])
def test_a_citation_that_points_nowhere_fails(tmp_path, text, broken):
  citing = tmp_path / "cites.py"
  citing.write_text(text + "\n")
  assert len(citations(citing)) == 1
  problems = []
  for name, heading in citations(citing):
    target = resolve(name, citing)
    problems += [] if target and heading_matches(heading, headings(target)) else [name]
  assert bool(problems) is broken


def test_a_citation_in_single_quotes_is_refused(tmp_path):
  citing = tmp_path / "summary.py"
  citing.write_text("""print(f"(dx_min is the palm side: see the README, 'The palm-side "\n"""
                    """      f"border').")\nopen('README.md', 'w')\n""")
  assert broken_citations(citing) == [
      "summary.py: README, '...: cite a heading in double quotes"]


def test_a_link_with_a_wrong_anchor_or_path_fails():
  page = ROOT / "docs" / "bandwidth.md"
  assert "the-palm-side-border" in slugs(headings(ROOT / "docs" / "calibration.md"))
  assert "make-bench-on-this-cpu" in slugs(headings(ROOT / "BENCHMARKS.md"))
  assert slugs(["A", "A", "`x` y"]) == {"a", "a-1", "x-y"}
  # read as if it were a line of docs/bandwidth.md
  text = ("[a](calibration.md#the-palm-side-borders) [b](calibraton.md) [c](#on-the-chosen-model) "
          "[d](#on-the-chosen-mode) [e](calibration.md#the-palm-side-border) "
          "![f](../figures/regrasp.png) ![g](figures/regrasp.png) `[h](nowhere.md)`\n")
  assert [b.split(": ", 1)[1] for b in broken_links(page, text)] == [
      "(calibration.md#the-palm-side-borders): no heading with the anchor #the-palm-side-borders",
      "(calibraton.md): no such file",
      "(#on-the-chosen-mode): no heading with the anchor #on-the-chosen-mode",
      "(figures/regrasp.png): no such file"]


def test_the_readme_quotes_the_engine_priors_the_code_uses():
  """The README's priors of engine = "auto" are engines/choice.py's, with the hosts they were
  measured on."""
  from mjx_reflex.engines import choice
  text = _flat((ROOT / "README.md").read_text())
  assert (f"{choice.PRIOR_C_PER_CORE:g} rollouts/s per core for C MuJoCo (a 16-core Intel Xeon "
          "host)") in text
  assert f"{choice.PRIOR_MJX:g} for MJX (one NVIDIA H200, 16 host cores)" in text
  # the C prior is the grid calibration's 16 one-core sweeps of 1,836 rollouts in 164 s
  assert "16 sweeps of 1,836 rollouts ran as 16 one-core processes" in text
  assert "in 164 s on a 16-core Intel Xeon host" in text
  assert round(16 * 1836 / 164 / 16, 1) == choice.PRIOR_C_PER_CORE
  # MJX's and MuJoCo Warp's are their warm paper sweeps on one H200, each run as one batch
  runs = json.loads((ROOT / "results" / "gpu_engines.json").read_text())["result"]["runs"]
  for run, prior in (("mjx_warm", choice.PRIOR_MJX), ("mjx_warp_warm", choice.PRIOR_MJX_WARP)):
    assert round(runs[run]["batch_size"] / runs[run]["sweep_wall_s"], 1) == prior
  assert f"{choice.PRIOR_MJX_WARP:g} for MJX on MuJoCo Warp (one NVIDIA H200, 16 host cores" in text


def test_the_readmes_settings_are_the_files_and_the_codes():
  """The README's numbers that are settings, not results: each as the sweep, shelf and tune
  files and the code have it."""
  from mjx_reflex.engines import choice
  from mjx_reflex.experiments import config, shelf
  from mjx_reflex.experiments.grid import sweep
  from mjx_reflex.experiments.tuning import search
  text = _flat((ROOT / "README.md").read_text())
  cfg = config.load_config(ROOT / "sweeps" / "paper_grid.toml")
  assert (f"{len(cfg.xs_mm)} x {len(cfg.ys_mm)} cells, {cfg.replicas} replicas a cell" in text)
  assert f"jittered by up to {cfg.perturb.position * 1000:g} mm" in text
  rollouts = len(cfg.xs_mm) * len(cfg.ys_mm) * len(cfg.controllers) * cfg.replicas
  assert text.count(f"{rollouts:,} rollouts") >= 2
  assert f"{cfg.pitch_mm:g} mm grid" in text
  assert cfg.cparams.open_spread == 0.02 and "2 cm wider a side" in text
  assert f"a friction of {cfg.hand.tip_friction:g}" in text
  shelves = shelf.load(ROOT / "sweeps" / "clutter.toml").shelf.scenes
  assert f"{shelves} shelves of the paper's" in text
  tc = search.load(ROOT / "sweeps" / "tune" / "full_reflex.toml")
  assert f"({tc.sampler.upper().replace('NSGA2', 'NSGA-II')}, {tc.trials} trials)" in text
  assert f"every whole sweep of {choice.MIN_ROLLOUTS:,} rollouts or more" in text
  assert text.count(f"host of {sweep.AUTO_JOBS_MIN_CORES} cores or more") == 2
  studies = ROOT / "sweeps" / "studies"
  for name, what in (("shelf_camera", "runs of {} shelves"), ("shelf_density", "densities, {} "
                                                                             "shelves each")):
    raw, _ = config.load(studies / f"{name}.toml", "clutter")
    assert what.format(raw["shelf"]["scenes"]) in text, name
  frame = re.search(r"displaced (\d+) mm ahead of.*?--cell (\d+),0 ", text)
  assert frame and frame.group(1) == frame.group(2)  # the frame's caption is its command's cell
  levers = config.variants(config.load_config(studies / "physics_levers.toml"))
  assert f"do to the areas, {len(levers)} sweeps" in text
