"""reproduce's intervals stage on a finished reproduction folder, without retraining.

``brakedist reproduce`` now calibrates intervals on the session protocol's out-of-fold
predictions and measures them on its fresh sessions (``experiments.fresh_intervals``). This
script runs that stage on a reproduction written before it existed (e.g. a default-profile
run), from what the folder holds: the CNN fold runs' test predictions (predictions.csv) and
checkpoints, ``ordertrack``'s saved fold models, the references refitted per fold, the
ensemble of ours; MiniRocket is not saved, so it is left out. The folder is only read
(its fresh set must be the one its protocol names, else the script stops). Writes
benchmarks/studies/results/reproduce_intervals_default.json and, in ``--out``, results.json with the
``intervals`` section, intervals_fresh.csv and report.html (runs/, sweep/ and fresh_data/
linked to RUN's).

Run: ``nice .venv/bin/python benchmarks/studies/check_reproduce_intervals.py RUN --out DIR``
(a few minutes on 2 shared cores for the default profile: the CNNs predict the fresh set).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
import time
from pathlib import Path

from rich.console import Console

from brakedist.data.dataset import load_dataset
from brakedist.data.layout import PAPER_LENGTH
from brakedist.data.windows import gather
from brakedist.experiments.fresh import (
    FoldModels,
    FreshRequest,
    fresh_config,
    fresh_evaluation,
    simulated_with,
)
from brakedist.experiments.fresh_intervals import interval_stage, intervals_markdown, read_oof
from brakedist.experiments.profiles import get_profile
from brakedist.experiments.rows import ensemble_rows
from brakedist.experiments.scoring import reference_predictions
from brakedist.experiments.stages import Context, DataResult
from brakedist.experiments.summary import headline_of
from brakedist.models.ordertrack import OrderTracker
from brakedist.results import Results, plain
from brakedist.runfolder import ReproductionFolder, RunSpec, split_for

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # benchmarks/: _provenance
from _provenance import write_result  # noqa: E402

OUT = Path(__file__).parent / "results" / "reproduce_intervals_default.json"


def _link_fresh(src: Path, dest: Path, cfg) -> None:
    """``dest``: RUN's fresh set, file by file hard-linked (read, never written here).

    A protocol field added since RUN was simulated, at its default, is the same protocol:
    ``dest``'s simulation.json names it, so ``fresh_evaluation`` reads the set as it is.
    Any other difference stops the script (that set is not the one the protocol names).
    """
    recipe = json.loads((src / "simulation.json").read_text())
    now = json.loads(json.dumps(dataclasses.asdict(cfg), default=list))
    defaults = {f.name: f.default for f in dataclasses.fields(cfg)}
    for key in set(now) | set(recipe["protocol"]):
        if recipe["protocol"].get(key, defaults.get(key)) != now.get(key):
            raise SystemExit(f"RUN/fresh_data differs from its protocol in {key!r}: not used")
    dest.mkdir(parents=True, exist_ok=True)
    for p in src.iterdir():  # hard links: the data layer refuses symbolic ones
        if p.name == "simulation.json" or (dest / p.name).exists():
            continue
        if p.is_dir():
            shutil.copytree(p, dest / p.name, copy_function=os.link)
        else:
            os.link(p, dest / p.name)
    recipe["protocol"] = now
    (dest / "simulation.json").write_text(json.dumps(recipe, indent=2))
    assert simulated_with(dest, cfg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path, help="a reproduction folder (results.json, runs/)")
    ap.add_argument("--out", type=Path, required=True, help="where results.json and the report go")
    args = ap.parse_args()
    t0 = time.time()
    run = args.run.resolve()
    res = json.loads((run / "results.json").read_text())
    prof = get_profile(res["profile"])
    seed, data = int(res["seed"]), res["data"]
    ds = load_dataset(data, progress=False)
    cfg = fresh_config(Path(data), prof, seed, res["fresh"]["seed"])
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    for name in ("runs", "sweep"):
        if not (out / name).exists():
            (out / name).symlink_to(run / name)
    _link_fresh(ReproductionFolder(run).fresh_data, ReproductionFolder(out).fresh_data, cfg)

    folds = prof.session_folds
    oof: dict[str, dict] = {}
    trackers = {}
    for fold in folds:
        spec = RunSpec(
            dataset=data,
            model="linear",
            protocol="session",
            fold=fold,
            length=PAPER_LENGTH,
            seed=seed,
            k=prof.k,
        )
        split = split_for(ds, spec)
        for name, pred in reference_predictions(ds, split).items():
            oof.setdefault(name, {})[fold] = (split.test.session, pred)
        trackers[fold] = OrderTracker.load(
            ReproductionFolder(run).run("ordertrack", "session", fold).ordertrack_npz
        )
        det = trackers[fold].predict_details(gather(ds, split.test))
        oof.setdefault("ordertrack", {})[fold] = (split.test.session, det["distance_ft"])
        for plan in prof.models:
            fold_dir = ReproductionFolder(run).run(plan.name, "session", fold)
            got = read_oof(ds, fold_dir.predictions_csv)
            if got is not None:
                oof.setdefault(plan.name, {})[fold] = got
    ctx = Context(out=Path(run), prof=prof, seed=seed, _ds=ds)
    oof.update(ensemble_rows(ctx, DataResult(str(data), {}, {}), "session").oof)
    t_oof = time.time() - t0

    t = time.time()
    console = Console(stderr=True)
    req = FreshRequest(ds, str(data), Path(out), prof, seed, cfg.seed)
    _, preds = fresh_evaluation(req, FoldModels({"ordertrack": trackers}, {}), console)
    keep = preds.as_dict() if preds is not None else {}
    t_fresh = time.time() - t
    rows = res["rows"]
    kinds = {r["model"]: r["kind"] for r in rows if r["protocol"] == "session"}
    best = headline_of(rows).get("best_model")
    t = time.time()
    section = interval_stage(ds, oof, keep, kinds, folds, out, best)
    t_stage = time.time() - t

    res["intervals"] = section
    typed = Results.from_dict(plain(res))  # the schema checks the section
    typed.save(out / "results.json")
    (out / "intervals.md").write_text("\n".join(intervals_markdown(typed.to_dict()["intervals"])))
    from brakedist.report import write_report  # matplotlib: only here

    write_report(out)
    write_result(
        OUT,
        {
            "run": str(run),
            "profile": res["profile"],
            "command": f"benchmarks/studies/check_reproduce_intervals.py {run} --out {out}",
            "seconds": {"oof": t_oof, "fresh_predictions": t_fresh, "stage": t_stage},
            "intervals": typed.to_dict()["intervals"],
        },
    )
    print("\n".join(intervals_markdown(typed.to_dict()["intervals"])))


if __name__ == "__main__":
    main()
