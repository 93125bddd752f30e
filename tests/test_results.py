"""The docs quote the committed results (results/*.json), and nothing else: every generated table
and every quoted number of README, BENCHMARKS and docs/ is what the result it names holds
(mjx_reflex.report.results; `python scripts/results.py docs` rewrites them)."""

import json
import pathlib

import pytest

from mjx_reflex.report import doc_tables, results

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_every_table_and_quote_of_the_docs_is_the_committed_result():
  pages = results.pages()
  assert {p.name for p in pages} >= {"README.md", "BENCHMARKS.md", "readings.md",
                                     "objects-and-shelf.md", "calibration.md"}
  found = sum(len(results.TABLE.findall(p.read_text())) + len(results.QUOTE.findall(
      p.read_text())) for p in pages)
  assert found >= 20  # the docs do quote results
  bad = [b for p in pages for b in results.problems(p, doc_tables.TABLES)]
  assert not bad, "\n".join(bad)


def test_every_table_is_used_and_every_result_is_quoted():
  text = "".join(p.read_text() for p in results.pages())
  used = {m.group("name") for m in results.TABLE.finditer(text)}
  assert used == set(doc_tables.TABLES)
  quoted = {m.group("result") for m in results.QUOTE.finditer(text)}
  tables = {"paper-grid": "paper_grid", "grid-shape": "paper_grid", "rows-ahead": "rows_ahead",
            "empty-close": "empty_close", "paper-grid-step5": "paper_grid_step5",
            "paper-grid-2ms": "paper_grid_2ms",
            "calibration-grid": "calibration_grid",
            "calibration-grid-numbers": "calibration_grid_numbers",
            "calibration-baseline": "calibration", "clutter-objects": "clutter",
            "clutter-failures": "clutter", "clutter-failures-others": "clutter",
            "clutter-shown": "clutter",
            "shelf-camera": "shelf_camera", "variation-ci-paper-grid": "goldens",
            "variation-ci-coarse-grid": "goldens", "variation-paper-grid": "goldens",
            "objects": "objects", "targets": "targets", "shelf-density": "shelf_density",
            "study-readings": "readings", "study-sensitivity": "sensitivity",
            "bandwidth-control-rate": "bandwidth", "bandwidth-sensor-rate": "bandwidth",
            "bandwidth-latency": "bandwidth", "bandwidth-noise": "bandwidth",
            "bandwidth-speed-rate": "bandwidth"}
  assert set(tables) == set(doc_tables.TABLES)
  committed = {p.stem for p in results.RESULTS.glob("*.json")}
  assert committed == quoted | set(tables.values()), "a result no page quotes, or the reverse"


def test_every_result_says_where_it_comes_from():
  for path in sorted(results.RESULTS.glob("*.json")):
    doc = json.loads(path.read_text())
    assert doc["name"] == path.stem and doc["what"] and doc["command"], path.name
    prov = doc["provenance"]
    assert "cores of" in prov["machine"], path.name
    assert len(prov["commit"]) == 40 and prov["mujoco"] and prov["jax"], path.name


def _page(tmp_path, text):
  page = tmp_path / "page.md"
  page.write_text(text)
  return page


def test_a_quote_that_differs_from_its_result_is_found(tmp_path):
  folder = tmp_path / "results"
  results.write("demo", "a demo", "none", {"a": {"b": [0.5, 12345.678]}, "x": 0.0123},
                folder=folder)
  good = ("<!-- q: demo a.b.0 pct -->50 %<!-- /q --> and <!-- q: demo a.b.1 ,.0f -->12,346"
          "<!-- /q --> and <!-- q: demo x mm1 -->12.3<!-- /q --> <!-- q: demo x cm2 -->1.23"
          "<!-- /q -->")
  assert results.problems(_page(tmp_path, good), {}, folder) == []
  for wrong in ("51 %", "50%"):
    page = _page(tmp_path, good.replace("50 %", wrong, 1))
    assert len(results.problems(page, {}, folder)) == 1
  page = _page(tmp_path, "<!-- q: demo a.c .2f -->1.00<!-- /q -->")
  assert "cannot be read (KeyError" in results.problems(page, {}, folder)[0]
  # the rewrite puts the result's value in
  fixed = results.render(good.replace("12,346", "9"), {}, folder)
  assert fixed == good


def test_a_table_that_differs_from_its_result_is_found(tmp_path):
  tables = {"t": lambda: "| a |\n| --- |\n| 1 |\n"}
  good = "x\n<!-- results-table: t -->\n| a |\n| --- |\n| 1 |\n<!-- /results-table -->\ny\n"
  assert results.problems(_page(tmp_path, good), tables) == []
  assert len(results.problems(_page(tmp_path, good.replace("| 1 |", "| 2 |")), tables)) == 1
  assert "no results table" in results.problems(_page(tmp_path, good), {})[0]
  assert results.render(good.replace("| 1 |", "| 2 |"), tables) == good


def test_the_paper_grid_result_is_the_golden_runs():
  """results/paper_grid.json and the paper sweep's golden come from the same run: the counted
  cells agree (make test-all reproduces the golden rollout for rollout)."""
  golden = json.loads((ROOT / "sweeps" / "golden" / "paper_grid_c.json").read_text())
  got = results.lookup("paper_grid", "controllers")
  for name, c in got.items():
    assert c["cells"] == golden["controllers"][name]["cells"], name


@pytest.mark.parametrize("value, fmt, want", [
    (0.823, "pct", "82 %"), (0.0254, "mm1", "25.4"), (0.0254, "mm0", "25"),
    (0.091, "cm1", "9.1"), (22187.5, ",.0f", "22,188"), (0.5, ".2f", "0.50"), (142, "d", "142"),
    (301.8, "min", "5 min 2 s"), (42.4, "min", "42 s"), (["a", "b", "c"], "len", "3"),
    ({"x": 1}, "len", "1"), (list(range(1200)), "len", "1,200"),
])
def test_formats(value, fmt, want):
  assert results.formatted(value, fmt) == want


def test_every_gpu_engines_area_lies_inside_the_c_engines_interval_of_its_run():
  """BENCHMARKS ("MuJoCo Warp"): every MJX and MuJoCo Warp sweep of the GPU run has each
  controller's area inside the 95 % interval of the C engine's sweep on the same host."""
  runs = json.loads((results.RESULTS / "gpu_engines.json").read_text())["result"]["runs"]
  ref = runs["c"]["area_95_mm2"]
  sweeps = [k for k, v in runs.items() if "area_mm2" in v and k != "c"]
  assert {"mjx_warp_cold", "mjx_warp_warm", "mjx_cold", "mjx_warm"} <= set(sweeps)
  for k in sweeps:
    for c, area in runs[k]["area_mm2"].items():
      assert ref[c][0] <= area <= ref[c][1], (k, c, area, ref[c])


def test_the_gpu_trial_agrees_with_the_c_engines_and_only_c_repeats_itself():
  """docs/tuning.md ("Enough evidence", a trial on a GPU): each MuJoCo Warp run of Table II's
  trial clears a fraction of the training shelves inside the C engine's 95 % interval on the
  same host, its grid successes lie within 5 of C's on each object's 221 cells (measured: 3 at
  most; float32 against float64 moves a few cells on the success set's edge), and the C
  engine's two runs of the same set are the same answer while Warp's are not."""
  eng = json.loads((results.RESULTS / "tune_trial_gpu.json").read_text())["result"]["engines"]
  c, warp = eng["c"]["sets"], eng["mjx_warp"]["sets"]
  assert eng["c"]["rc"] == eng["mjx_warp"]["rc"] == 0
  lo, hi = c["table_ii"]["shelf"]["cleared_95"]
  for run in ("table_ii", "table_ii_again"):
    assert lo <= warp[run]["shelf"]["cleared"] <= hi, run
    for obj, g in warp[run]["grid"].items():
      assert abs(g["successes"] - c["table_ii"]["grid"][obj]["successes"]) <= 5, (run, obj)
  assert c["table_ii"]["shelf"] == c["table_ii_again"]["shelf"]
  assert c["table_ii"]["grid"] == c["table_ii_again"]["grid"]
  assert warp["table_ii"]["shelf"]["successes"] != warp["table_ii_again"]["shelf"]["successes"]


def test_the_tuning_answer_the_docs_give_is_the_committed_study():
  """README "Tuned reflexes" and docs/tuning.md ("What the shipped study found"): the knee's
  held-out shelf success lies above Table II's, its intervals (over trials and over shelves)
  clear of Table II's, and its held-out grids hold more cells; the shelf end's held-out success
  lies inside Table II's interval and it loses on the bowl; the check kept both on their fresh
  seeds. The committed tuned sweep files hold the chosen trials' values."""
  from mjx_reflex.experiments import config
  res = json.loads((results.RESULTS / "tune.json").read_text())["result"]
  sh, check = res["heldout"]["shelves"], {r["number"]: r for r in res["check"]}
  knee, end, t2 = sh["knee"], sh["shelf_end"], sh["table_ii"]
  assert knee["rate_95"][0] > t2["rate_95"][1]
  assert knee["rate_95_shelves"][0] > t2["rate_95_shelves"][1]
  for grid in ("grid_cup", "grid_bowl"):
    assert res["heldout"][grid]["knee"]["cells"] > res["heldout"][grid]["table_ii"]["cells"]
  assert t2["rate_95"][0] <= end["rate"] <= t2["rate_95"][1]
  assert end["objects"]["bowl"]["rate"] < t2["objects"]["bowl"]["rate"] < \
      knee["objects"]["bowl"]["rate"]
  base = check[0]["check"]
  for role in ("knee", "shelf_end"):
    chosen = check[res["chosen"][role]["number"]]
    assert not res["chosen"][role]["base"] and role in chosen["roles"]
    assert chosen["check"][1] > base[1]
    cfg = config.load_config(ROOT / "sweeps" / "tune" / f"full_reflex_{role}.toml")
    assert cfg.cparams.trigger == chosen["params"]["controller"]["trigger"]
    for name, value in chosen["params"]["reflex"].items():
      assert getattr(cfg.cparams.reflex, name) == value, (role, name)
    assert cfg.cparams.open_spread == chosen["params"]["controller"]["open_spread"]
