"""What a reproduction folder has finished so far, stage by stage, with each training run's
own measurements: for a profile that runs over several sessions (the ``paper`` profile).

For every finished stage in ``RUN/stages`` (see ``brakedist reproduce --resume``) it
records the stage's wall seconds, and for each training fold the run's ``metrics.json``:
test MAE, best epoch, epochs run, the run's own training seconds (one uninterrupted fit
call; a run resumed from its checkpoint counts only the resumed part, and says so), the
precision it trained with and the number of training windows. Where ``RUN/results.json``
exists (the report stage ran) it is copied beside, with ``results.md``.

Writes ``benchmarks/results/reproduce_<profile>_<cpu>.json`` (``--out`` to change).

Run: ``.venv/bin/python benchmarks/stage_record.py RUN [--note TEXT]``
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from _provenance import RESULTS, cpu_tag, write_result

from brakedist.experiments.summary import PAPER_FT


def _trained_precision(run: Path) -> str | None:
    """The precision in the run's checkpoint (metrics.json has it since 092d9bf)."""
    ckpt = run / "best.ckpt"
    if not ckpt.is_file():
        return None
    from brakedist.train.checkpoint import load_checkpoint

    _, meta = load_checkpoint(ckpt)
    return meta.get("train_config", {}).get("precision")


def _fold(run: Path, stage: dict) -> dict:
    metrics_path = run / "metrics.json"
    m = json.loads(metrics_path.read_text()) if metrics_path.is_file() else {}
    curves = run / "curves.csv"
    n_curve = max(0, len(curves.read_text().splitlines()) - 1) if curves.is_file() else None
    return {
        "run": str(run),
        "reused": bool(stage["result"].get("reused")),
        "mae_ft": m.get("mae_ft"),
        "rmse_ft": m.get("rmse_ft"),
        "best_epoch": m.get("best_epoch"),
        "epochs_run": m.get("epochs_run"),
        "epochs_in_curves": n_curve,
        "train_seconds": m.get("train_seconds"),
        "precision": m.get("precision") or _trained_precision(run),
        "n_train_windows": m.get("n_train_windows"),
    }


def record(out: Path) -> dict:
    """The finished stages of the reproduction in ``out``."""
    stages_dir = out / "stages"
    stages: dict[str, dict] = {}
    for path in sorted(stages_dir.rglob("*.json")):
        saved = json.loads(path.read_text())
        name = saved["stage"]
        entry: dict = {"seconds": saved["result"].get("seconds")}
        parts = name.split("/")
        if len(parts) == 3:  # MODEL/PROTOCOL/foldK
            model, protocol, fold = parts
            entry.update(_fold(out / "runs" / model / protocol / fold, saved))
        elif saved["result"].get("rows"):
            entry["rows"] = [
                {k: r.get(k) for k in ("model", "protocol", "n_folds", "mae_ft_mean", "note")}
                for r in saved["result"]["rows"]
            ]
        stages[name] = entry
    profile = None
    data = stages_dir / "data.json"
    if data.is_file():
        profile = json.loads(data.read_text())["key"]["profile"]["name"]
    return {"profile": profile, "run": str(out), "stages": stages}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", type=Path, help="a reproduction folder (reproduce --out)")
    ap.add_argument("--out", type=Path, default=None, help="JSON to write")
    ap.add_argument("--note", default="", help="how it was run (load, stops and resumes)")
    args = ap.parse_args()
    rec = record(args.run)
    rec["what"] = (
        "the finished stages of a reproduction folder, each training fold with its run's own "
        "measurements (benchmarks/stage_record.py)"
    )
    rec["paper_ft"] = PAPER_FT
    rec["note"] = args.note
    name = f"reproduce_{rec['profile'] or 'unknown'}_{cpu_tag()}"
    path = args.out or RESULTS / f"{name}.json"
    for part in ("results.json", "results.md"):
        src = args.run / part
        if src.is_file():
            shutil.copyfile(src, path.with_name(f"{name}_{part}"))
    write_result(path, rec)
    print(path)


if __name__ == "__main__":
    main()
