"""The documentation cannot drift: the CLI page is generated, the benchmarks are indexed and
every stored result says where it came from."""

from __future__ import annotations

import json
from pathlib import Path

from conftest import load_module

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks"
PROVENANCE = {"commit", "date", "cpu", "python", "torch", "command"}
#: The flags every stored file records (files from before the exact CPU header hold these).
CPU_FLAGS = {"avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile"}
#: What a file written now records besides: the CPU by vendor, family/model, and more flags.
CPU_IDS = {"vendor", "family", "model_number", "stepping"}
NEW_FLAGS = {"fma", "avx512_vnni", "amx_int8"}


def test_the_cli_page_is_the_cli():
    gen = load_module(ROOT / "docs" / "gen_cli.py")
    text = gen.render()
    assert (ROOT / "docs" / "cli.md").read_text() == text, "run python docs/gen_cli.py"
    for name in ("simulate", "train", "evaluate", "predict", "stream", "export", "calibrate"):
        assert f"## brakedist {name}\n" in text and f"Usage: brakedist {name}" in text


def test_the_benchmarks_index_lists_every_script():
    index = (BENCH / "README.md").read_text()
    scripts = [p for p in [*BENCH.glob("*.py"), *BENCH.glob("studies/*.py")]]
    scripts = [p.name for p in scripts if not p.name.startswith("_")]
    assert len(scripts) >= 15
    assert [s for s in scripts if f"`{s}" not in index] == []


def test_every_result_file_says_where_it_came_from():
    files = [*BENCH.glob("results/*.json"), *BENCH.glob("studies/results/*.json")]
    assert len(files) >= 30
    for path in files:
        prov = json.loads(path.read_text())["provenance"]
        assert PROVENANCE <= set(prov), path.name
        assert CPU_FLAGS <= set(prov["cpu"]["flags"]) and prov["cpu"]["model"], path.name
        assert prov["command"].startswith(("python ", "unknown")), path.name


def test_the_provenance_header_measures_this_machine(tmp_path):
    prov = load_module(BENCH / "_provenance.py")
    out = prov.write_result(tmp_path / "r.json", {"figure": 1.5, "provenance": "stale"})
    rec = json.loads(out.read_text())
    assert list(rec) == ["provenance", "figure"] and rec["figure"] == 1.5
    head = rec["provenance"]
    assert PROVENANCE <= set(head) and set(head["cpu"]["flags"]) == CPU_FLAGS | NEW_FLAGS
    # the CPU is named by what /proc/cpuinfo says, exactly, not by a generation
    assert CPU_IDS <= set(head["cpu"])
    kind = prov.cpu_kind(head["cpu"])
    assert kind.startswith(head["cpu"]["model"].split(" (")[0]) and "Zen" not in kind
    if isinstance(head["cpu"]["family"], int):
        assert f"family {head['cpu']['family']} model {head['cpu']['model_number']}" in kind
    old = {"model": "AMD EPYC", "cores": 2, "flags": dict.fromkeys(CPU_FLAGS, False)}
    old["flags"] |= {"avx2": True, "avx512f": True, "avx512_bf16": True}
    assert prov.cpu_kind(old) == "AMD EPYC (AVX512-BF16, no AMX)"
    assert head["date"].endswith("Z") and head["command"].startswith("python ")
    assert prov.cars_label([0, 1, 49, 50, 51]) == "0_1_49-51"
    assert prov.cars_label([26, 27, 28, 29, 33, 34, 35]) == "26-29_33-35"
    assert prov.cpu_tag() in {"amx", "avx512_bf16", "avx512", "avx2", "cpu"}
