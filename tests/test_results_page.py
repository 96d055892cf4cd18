"""tools/results_page.py: tables from stored outputs, --list, --render-only, --run, and its errors."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from tools.results_page import (DEFAULT_RESULTS, ResultsPageError, build_page, display_command, load_spec, page_tables,
                                render_table)

REPO = Path(__file__).resolve().parents[1]
TOOL = REPO / "tools" / "results_page.py"
SPEC = REPO / "docs" / "results_spec.yaml"
PAGE = REPO / "docs" / "results.md"


def tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], capture_output=True, text=True, timeout=120, cwd=REPO)


def write_json(path: Path, data) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data))
    return path


SMALL_SPEC = """\
title: Small page
intro: Two sections.
groups:
  - title: Odometry
    sections:
      - name: bench
        title: A bench
        intro: The bench's intro.
        commands:
          - python tools/bench_odometry.py kitti/01 --methods kiss-icp,rienet --repeat 2 --output {out}
        table:
          source: odometry
          labels: [method]
          columns:
            - {header: "ATE [m]", cell: "{ate_rmse_m:.4g}"}
            - {header: "RPE trans [cm]", cell: "{rpe_trans_cm:.2f}"}
            - {header: time vs kiss-icp (rounds), cell: "{time_vs_kiss_icp}"}
            - {header: loop closures, cell: "{loop_closures}"}
          rows:
            - {labels: [kiss-icp], file: odometry.json, method: kiss-icp}
            - {labels: [rienet], file: odometry.json, method: rienet}
        notes: The bench's notes.
      - name: printed
        title: A printed table
        commands:
          - python tools/train_pack.py --settings configs/train_teacher.json --validate registration/weights/fast.pt
        static: |
          | weights | AUC |
          |---|---|
          | `fast.pt` | 0.572 |
"""

ODOMETRY_ROWS = [
    {"sequence": "kitti/01", "method": "kiss-icp", "ate_rmse_m": 0.04606723, "rpe_trans_m": 0.0382090868,
     "time_ratio_to_kiss_icp": 1.0, "time_ratio_rounds": [1.0, 1.0], "loop_closures": None},
    {"sequence": "kitti/01", "method": "rienet", "ate_rmse_m": 0.04606723, "rpe_trans_m": 0.0382090868,
     "time_ratio_to_kiss_icp": 1.3521, "time_ratio_rounds": [1.2474, 1.4309], "loop_closures": 0,
     "unknown_key": "ignored"},
]


@pytest.fixture
def small(tmp_path: Path) -> Path:
    spec = tmp_path / "spec.yaml"
    spec.write_text(SMALL_SPEC)
    return spec


def test_odometry_table_from_a_bench_odometry_json(small: Path, tmp_path: Path) -> None:
    section = load_spec(small).sections()[0]
    write_json(tmp_path / "results" / "bench" / "odometry.json", ODOMETRY_ROWS)
    assert render_table(section, tmp_path / "results" / "bench") == (
        "| method | ATE [m] | RPE trans [cm] | time vs kiss-icp (rounds) | loop closures |\n"
        "|---|---|---|---|---|\n"
        "| kiss-icp | 0.04607 | 3.82 | 1.0 | – |\n"
        "| rienet | 0.04607 | 3.82 | 1.352 (1.247–1.431) | 0 |")


def test_the_spec_renders_the_pages_train_step_and_registration_tables(tmp_path: Path) -> None:
    sections = {s.name: s for s in load_spec(SPEC).sections()}
    folder = tmp_path / "train-step"
    write_json(folder / "threads2.json", {"threads": 2, "old_s": 1.3970, "new_s": 0.2884, "new_global_s": 0.4310,
                                          "new_guided_s": 0.1420, "ratios": [4.71, 4.84, 5.65]})
    write_json(folder / "threads1.json", {"threads": 1, "old_s": 2.2931, "new_s": 0.4310, "new_global_s": 0.6490,
                                          "new_guided_s": 0.2130, "ratios": [5.04, 5.34, 5.63]})
    assert render_table(sections["train-step"], folder) == page_tables(PAGE.read_text())["train-step"]
    assert render_table(sections["train-step"], folder).splitlines()[2] == (
        "| 2, the other core idle | 1397 ms | 288 ms (431 / 142) | 2,577 → 12,483 | 4.84× (4.71–5.65) |")

    folder = tmp_path / "registration-gap1"
    base = {"mae_r_deg": 0.05, "mae_t_m": 0.03, "ms_per_pair": 101.4, "pairs": 38, "gap": 1}
    for name, mie_r, mie_t, auc, right in [("init", 0.1726, 0.0079, None, None), ("rienet-fast-guided", 0.1139, 0.0739, 0.713, 0.25),
                                           ("teacher-guided", 0.1013, 0.0771, 0.7911, 0.2521),
                                           ("paperloss-guided", 0.1122, 0.0757, 0.693, 0.214),
                                           ("wide-guided", 0.0986, 0.0720, 0.789, 0.255), ("icp", 0.0503, 0.0248, None, None)]:
        write_json(folder / "gap1" / f"{name}.json", dict(base, method=name, mie_r_deg=mie_r, mie_t_m=mie_t,
                                                          inlier_auc=auc, right_fraction=right))
    rows = render_table(sections["registration-gap1"], folder).splitlines()
    assert rows[2] == "| the guess | 0.173 | 0.008 | – | – | 101 |"
    assert rows[4] == "| `fast_teacher.pt` guided | 0.101 | 0.077 | 0.791 | 0.252 | 101 |"
    assert rows[6] == "| `wide.pt` guided | 0.099 | 0.072 | 0.789 | 0.255 | 101 |"


def test_frontend_speed_rows_give_the_rounds_spans_the_stage_split_and_the_ratio_without_reinit(tmp_path: Path) -> None:
    section = {s.name: s for s in load_spec(SPEC).sections()}["frontend-speed"]
    stages = dict(prepare_ms=12.2, rienet_ms=14.1, refine_ms=18.5, covariance_ms=1.6, keyframe_ms=2.8,
                  loop_closure_ms=0.0, graph_ms=0.3, reinit_ms=3.1, other_ms=7.3)
    for name in ("city_every_frame", "city_triggers"):
        write_json(tmp_path / f"{name}.json", {
            "baseline": "kiss-icp", "candidate": "rienet", "frames": 78, "ratio": 2.506, "baseline_ms": 22.7,
            "candidate_ms": 56.9, "candidate_stages": stages, "ratio_without_reinit": 2.4,
            "rounds": [{"baseline_ms": 22.2, "candidate_ms": 55.6166, "candidate_stages": stages},
                       {"baseline_ms": 23.2, "candidate_ms": 58.0, "candidate_stages": stages}]})
    for name in ("kitti01_every_frame", "kitti01_triggers"):
        write_json(tmp_path / f"{name}.json", {"frames": 40, "ratio": 1.465, "baseline_ms": 87.0, "candidate_ms": 128.0,
                                               "candidate_stages": None, "ratio_without_reinit": 1.4,
                                               "rounds": [{"baseline_ms": 85.5, "candidate_ms": 124.5},
                                                          {"baseline_ms": 89.5, "candidate_ms": 132.3}]})
    rows = render_table(section, tmp_path).splitlines()
    assert rows[2] == ("| KITTI raw city, 78 frames | triggers (default) | 22.2–23.2 | 55.6–58.0 | 2.506 (2.500–2.505) | 2.400 | "
                       "12.2 / 14.1 / 18.5 / 1.6 / 2.8 / 3.1 / 7.3 |")
    assert rows[3].startswith("|  | every_frame | 22.2–23.2 |")
    assert rows[4] == ("| KITTI 01 highway, 40 frames | triggers (default) | 85.5–89.5 | 124.5–132.3 | 1.465 (1.456–1.478) | "
                       "1.400 | – |")


def test_list_names_every_section_with_its_commands() -> None:
    proc = tool("--list")
    assert proc.returncode == 0, proc.stderr
    spec = load_spec(SPEC)
    assert len(spec.sections()) >= 20
    for section in spec.sections():
        mark = " (static)" if section.is_static else ""
        assert f"{section.name}{mark}: {section.title}\n" in proc.stdout
        for command in section.commands:
            shown = display_command(command, f"results/bench/{section.name}")
            assert "\n".join("    " + line for line in shown.splitlines()) in proc.stdout
    assert "kitti01: KITTI 01 (40 frames, ~39 m of highway)\n" in proc.stdout
    assert ("    .venv/bin/python tools/bench_odometry.py kitti/01 --data-root ../shared/data/kitti --methods kiss-icp,rienet "
            "--repeat 5 \\\n        --output results/bench/kitti01\n") in proc.stdout
    assert "train-teacher (static): The teacher against the paper's losses alone\n" in proc.stdout
    assert ("    # results/bench/deskewing/sweep.yaml: data: {synthetic: {seed: 1290192804, sweep_distortion: true}}\n"
            in proc.stdout)


def test_the_committed_page_is_the_spec_rendered_with_its_own_tables() -> None:
    text, origins = build_page(load_spec(SPEC), DEFAULT_RESULTS, PAGE.read_text(), prefer=lambda section: False)
    assert text == PAGE.read_text()
    assert origins["kitti01"] == "page" and origins["train-teacher"] == "static"


def test_render_only_from_fixture_outputs(small: Path, tmp_path: Path) -> None:
    results, page = tmp_path / "results", tmp_path / "page.md"
    write_json(results / "bench" / "odometry.json", ODOMETRY_ROWS)
    proc = tool("--render-only", "--spec", str(small), "--page", str(page), "--results", str(results))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[:2] == ["bench: outputs", "printed: static"]
    text = page.read_text()
    for piece in ["# Small page\n", "## Odometry\n", "### A bench\n", "### A printed table\n", "The bench's notes.",
                  f".venv/bin/python tools/bench_odometry.py kitti/01 --methods kiss-icp,rienet --repeat 2 --output {results / 'bench'}\n",
                  ".venv/bin/python tools/train_pack.py --settings configs/train_teacher.json --validate registration/weights/fast.pt\n",
                  "# static table: the command prints its figures",
                  "<!-- table: bench -->\n| method | ATE [m] |", "| rienet | 0.04607 | 3.82 | 1.352 (1.247–1.431) | 0 |\n<!-- /table: bench -->",
                  "<!-- table: printed -->\n| weights | AUC |\n|---|---|\n| `fast.pt` | 0.572 |\n<!-- /table: printed -->"]:
        assert piece in text
    assert text.index("### A bench") < text.index("tools/bench_odometry.py") < text.index("<!-- table: bench -->")


def test_a_malformed_output_is_an_error_naming_the_file(small: Path, tmp_path: Path) -> None:
    section = load_spec(small).sections()[0]
    bad = tmp_path / "bench" / "odometry.json"
    bad.parent.mkdir()
    bad.write_text('[{"method": "kiss-icp", "ate_rmse_m": 0.05,')
    with pytest.raises(ResultsPageError, match=rf"^{re.escape(str(bad))}: not valid JSON"):
        render_table(section, bad.parent)
    write_json(bad, [dict(ODOMETRY_ROWS[0], ate_rmse_m="0.05"), ODOMETRY_ROWS[1]])
    with pytest.raises(ResultsPageError, match=rf"^{re.escape(str(bad))}: 'ate_rmse_m' should be float, got \"0.05\""):
        render_table(section, bad.parent)
    write_json(bad, ODOMETRY_ROWS[:1])
    with pytest.raises(ResultsPageError, match=rf"^{re.escape(str(bad))}: 0 runs match rienet \(it holds: kitti/01 kiss-icp\)"):
        render_table(section, bad.parent)
    bad.write_text("{")
    proc = tool("--render-only", "--spec", str(small), "--page", str(tmp_path / "p.md"), "--results", str(tmp_path))
    assert proc.returncode == 1 and proc.stderr.startswith(f"error: {bad}: not valid JSON")


def test_run_renders_the_section_it_ran_and_keeps_the_others_from_the_page(tmp_path: Path) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(SMALL_SPEC.replace("    sections:\n", textwrap.indent(textwrap.dedent("""\
        sections:
          - name: logging
            title: Logging
            configs:
              - {name: c.yaml, text: "odometry: {refine: false}"}
            commands:
              - argv: python -c "import json; print(json.dumps(dict(ms_per_frame=2.31, ms_per_frame_incl_close=2.44)))"
                stdout: logging.json
            table:
              source: logging
              labels: [frames]
              columns:
                - {header: ms per frame, cell: "{ms_per_frame:.1f}–{ms_per_frame_incl_close:.1f}"}
              rows:
                - {labels: ["300"], file: logging.json}
        """), "    "), 1))
    page, results = tmp_path / "page.md", tmp_path / "results"
    page.write_text("<!-- table: bench -->\n| kept | table |\n|---|---|\n<!-- /table: bench -->\n")
    proc = tool("--run", "logging", "--spec", str(spec), "--page", str(page), "--results", str(results))
    assert proc.returncode == 0, proc.stderr
    tables = page_tables(page.read_text())
    assert tables == {"logging": "| frames | ms per frame |\n|---|---|\n| 300 | 2.3–2.4 |",
                      "bench": "| kept | table |\n|---|---|", "printed": "| weights | AUC |\n|---|---|\n| `fast.pt` | 0.572 |"}
    assert (results / "logging" / "c.yaml").read_text() == "odometry: {refine: false}\n"
    assert f"> {results / 'logging' / 'logging.json'}\n```" in page.read_text()


def test_a_failing_command_names_the_command_and_its_log(small: Path, tmp_path: Path) -> None:
    spec = tmp_path / "failing.yaml"
    spec.write_text(SMALL_SPEC.replace("python tools/bench_odometry.py kitti/01 --methods kiss-icp,rienet --repeat 2 --output {out}",
                                       "python -c \"import sys; sys.exit('no data here')\""))
    proc = tool("--run", "bench", "--spec", str(spec), "--page", str(tmp_path / "p.md"), "--results", str(tmp_path / "r"))
    log = tmp_path / "r" / "bench" / "commands.log"
    assert proc.returncode == 1
    assert proc.stderr.strip() == (f"error: section bench: `.venv/bin/python -c 'import sys; sys.exit('\"'\"'no data here'\"'\"')'` "
                                   f"exited with 1; its output: {log}")
    assert "no data here" in log.read_text()


def test_spec_and_selection_errors_name_the_file_and_the_place(small: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text(SMALL_SPEC.replace("{rpe_trans_cm:.2f}", "{rpe_trans_mm:.2f}"))
    with pytest.raises(ResultsPageError, match=rf"^{re.escape(str(bad))}: section bench, table, row 1, column 'RPE trans \[cm\]': "
                                               r"\{rpe_trans_mm\}: odometry records have no field 'rpe_trans_mm'$"):
        load_spec(bad)
    bad.write_text(SMALL_SPEC.replace("        static: |", "        table: {}\n        static: |"))
    with pytest.raises(ResultsPageError, match=r"section printed: give either 'table' or 'static'"):
        load_spec(bad)
    spec = load_spec(small)
    with pytest.raises(ResultsPageError, match=r"no section nope; sections: bench, printed"):
        spec.select(["nope"])
    with pytest.raises(ResultsPageError, match=r"section printed is static"):
        spec.select(["printed"])
    assert [s.name for s in spec.select([])] == ["bench"]


def test_the_page_describes_the_present_and_gives_every_table_its_command() -> None:
    text = PAGE.read_text()
    assert re.findall(r"(?i)\b(?:sessions?|previously|earlier|now|new)\b", text) == []
    spec = load_spec(SPEC)
    assert sorted(page_tables(text)) == sorted(s.name for s in spec.sections())
    for section in spec.sections():
        heading = text.index(f"### {section.title}\n")
        table = text.index(f"<!-- table: {section.name} -->")
        block = text[heading:table]
        assert block.count("```") == 2
        for command in section.commands:
            assert display_command(command, f"results/bench/{section.name}") in block
    assert len(text.splitlines()) < 800


def test_render_only_with_some_outputs_keeps_the_pages_rows_for_the_others(tmp_path: Path) -> None:
    spec = tmp_path / "spec.yaml"
    spec.write_text(SMALL_SPEC.replace(
        "            - {labels: [rienet], file: odometry.json, method: rienet}\n",
        "            - {labels: [rienet], file: odometry.json, method: rienet}\n"
        "            - {labels: [rienet seed 1], file: seed1/odometry.json, method: rienet}\n"))
    results, page = tmp_path / "results", tmp_path / "page.md"
    kept = ("| method | ATE [m] | RPE trans [cm] | time vs kiss-icp (rounds) | loop closures |\n|---|---|---|---|---|\n"
            "| kiss-icp | 0.05 | 4.00 | 1.0 | – |\n| rienet | 0.06 | 5.00 | 2.0 | 1 |")
    page.write_text(f"<!-- table: bench -->\n{kept}\n<!-- /table: bench -->\n")
    write_json(results / "bench" / "seed1" / "odometry.json", ODOMETRY_ROWS)
    proc = tool("--render-only", "--spec", str(spec), "--page", str(page), "--results", str(results))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.splitlines()[0] == "bench: outputs, 1 kept from the page"
    assert page_tables(page.read_text())["bench"].splitlines()[2:] == [
        "| kiss-icp | 0.05 | 4.00 | 1.0 | – |", "| rienet | 0.06 | 5.00 | 2.0 | 1 |",
        "| rienet seed 1 | 0.04607 | 3.82 | 1.352 (1.247–1.431) | 0 |"]
    (results / "bench" / "seed1" / "odometry.json").unlink()
    write_json(results / "bench" / "odometry.json", ODOMETRY_ROWS)
    page.write_text(f"<!-- table: bench -->\n{kept}\n<!-- /table: bench -->\n")
    proc = tool("--render-only", "--spec", str(spec), "--page", str(page), "--results", str(results))
    assert proc.returncode == 1
    assert proc.stderr.startswith("error: section bench: row rienet seed 1 has no stored output and the page's table "
                                  "has no such row")


def test_label_paths_fill_a_blank_label_from_the_row_above() -> None:
    from tools.results_page import label_paths, table_rows
    assert label_paths([["town", "kiss-icp"], ["", "rienet"], ["08", "rienet"], ["", ""]]) == [
        ("town", "kiss-icp"), ("town", "rienet"), ("08", "rienet"), ("08", "rienet")]
    header, rows = table_rows("| a | b | c |\n|---|---|---|\n| x | y | 1 |\n|  | z | 2 |", 2)
    assert header == "| a | b | c |" and rows == {("x", "y"): ["x", "y", "1"], ("x", "z"): ["", "z", "2"]}


def test_an_odometry_record_gives_the_time_per_reinitialisation_and_per_global_estimate(tmp_path: Path) -> None:
    from tools.results_page import OdometryRecord, Row, RowFile

    metrics = write_json(tmp_path / "metrics.json", {
        "method": "rienet", "frames": 10, "stage_ms": {"reinit_ms": 120.0},
        "reinitialisations": {"start": 1, "low_rate": 2, "gap": 0, "icp_health": 1, "kept_global": 0,
                              "global_runs": 3, "global_ms": 270.0}})
    record = OdometryRecord.load(metrics, Row(("x",), (RowFile("", "metrics.json"),), method="rienet"))
    assert record.reinit_summary == "start 1, low_rate 2, icp_health 1 (global kept 0)"
    assert record.ms_per_reinit == pytest.approx(300.0) and record.ms_per_global_estimate == pytest.approx(90.0)
