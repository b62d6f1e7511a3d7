"""Ship a generalist run's fine-tuned model in the package, as ``pretrained:NAME``.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/ship_model.py RUN [--name generalist]
        --command "a command that trained it" [--command ...]

``RUN`` is a folder that ``benchmarks/generalist.py --out RUN`` wrote: its
``finetune/model.zip``, ``results.json`` and the per-cell tables. Writes
``training/pretrained/NAME.zip`` (the model, its training record inside) and
``NAME.json`` (the record, with the scores it was measured with: each stage's
wall time and the run's total, the targets, and every table's overall figures and cells), the pair
published whole (:func:`cascade_env.io.atomic_files`). The record always says
its design (``pure`` where a record from before the key left it implicit).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from cascade_env.io import atomic_files
from training.records import RECORD_ATTRIBUTE, attach_training_record
from training.registry import PRETRAINED_DIR
from training.residual import design_entries, record_design
from training.sb3_models import load_model

MEASURED_ON = ("2-core CPU machine, shared; 20 seeded episodes per cell (seeds 50000+), against the expert on the "
               "same episodes")
TABLES = ("train", "held_out", "extrapolation", "factors")


def _cells(table: dict) -> dict[str, Any]:
    return {c["cell"]: {"policy": c["policy"], "expert": c["expert"]} for c in table["cells"]}


def scores(run: Path, commands: list[str]) -> dict[str, Any]:
    """The figures a shipped record carries, from the run's ``results.json`` and tables."""
    results = json.loads((run / "results.json").read_text())
    found: dict[str, Any] = {"command": commands, "measured_on": MEASURED_ON, "stages": results["stages"],
                             "total_wall_s": results.get("total_wall_s"), "targets": results["tables"]}
    for split in TABLES:
        table_path = run / f"finetune_{split}.json"
        if not table_path.is_file():
            continue
        table = json.loads(table_path.read_text())
        found[f"overall_{split}"] = table["overall"]
        found[f"cells_{split}"] = _cells(table)
        axes = run / f"finetune_{split}_axes.json"
        if split == "held_out" and axes.is_file():
            found["axes_held_out"] = json.loads(axes.read_text())["axes"]
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", type=Path, help="the generalist run's folder (benchmarks/generalist.py --out)")
    parser.add_argument("--name", default="generalist", help="the shipped name (pretrained:NAME)")
    parser.add_argument("--command", action="append", required=True,
                        help="a command that trained it (repeat for each, in order: a continued fine-tune's too)")
    parser.add_argument("--into", type=Path, default=PRETRAINED_DIR, help="the folder of shipped models")
    args = parser.parse_args()
    source = args.run / "finetune" / "model.zip"
    if not source.is_file() or not (args.run / "results.json").is_file():
        raise SystemExit(f"{args.run}: expected finetune/model.zip and results.json (benchmarks/generalist.py --out)")
    model = load_model(source)
    record = dict(getattr(model, RECORD_ATTRIBUTE))
    record.update(design_entries(*record_design(record)))
    attach_training_record(model, record)
    with atomic_files() as files:
        model.save(files.path(args.into / f"{args.name}.zip"))
        files.write_json(args.into / f"{args.name}.json", {**record, "scores": scores(args.run, args.command)})
    print(f"shipped {args.into / args.name}.zip and .json ({record['tasks']['name'] if record.get('tasks') else ''})")


if __name__ == "__main__":
    main()
