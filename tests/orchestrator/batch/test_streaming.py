"""The results dataset (one Parquet part per batch), resume from it, the lazy run
table and the batch sizes -- without FMUs or a cluster."""

from __future__ import annotations

import json
import pickle
from pathlib import Path
from typing import Any

import pytest

from orchestrator.batch.execution import (
    MAX_BATCH_RUNS,
    RunTable,
    _CostEstimate,
    done_mask,
    index_ranges,
)
from orchestrator.batch.results import (
    RESULTS,
    PartWriter,
    migrate_rows,
    part_files,
    read_columns,
    read_results,
    rows_table,
)
from orchestrator.batch.spec import expand, sweep_from_dict

TARGETS = ["plant.payload"]


def _row(i: int, run: str = "sofpd", status: str = "ok", **extra: Any) -> dict[str, Any]:
    row = {
        "run_id": f"r{i:05d}-{run}",
        "point": i,
        "run": run,
        "plant.payload": 0.1 * i,
        "status": status,
        "error": None if status == "ok" else "SimulationError: boom",
        "completed": status == "ok",
    }
    row.update(extra)
    return row


def _spec(**over: Any) -> Any:
    data: dict[str, Any] = {
        "name": "t",
        "experiment": "sofpd-vs-pd",
        "runs": ["sofpd", "pd"],
        "stop_time": 0.5,
        "parameters": [
            {"target": "plant.payload", "values": [0.0, 0.5, 1.0]},
            {"target": "plant.friction_scale", "range": {"start": 0.5, "stop": 1.5, "num": 4}},
        ],
    }
    data.update(over)
    return sweep_from_dict(data)


# ---------------------------------------------------------------------- parts
def test_each_write_appends_one_durable_part_and_never_touches_the_others(
    tmp_path: Path,
) -> None:
    w = PartWriter(tmp_path, TARGETS)
    first = w.write([_row(0), _row(1)])
    mtime = first.stat().st_mtime_ns
    second = w.write([_row(2)])
    assert part_files(tmp_path) == [second, first]  # the newest sorts first
    assert first.stat().st_mtime_ns == mtime
    assert not [p for p in (tmp_path / RESULTS).iterdir() if p.name.startswith(".")]
    assert [r["run_id"] for r in read_results(tmp_path)] == [f"r0000{i}-sofpd" for i in range(3)]
    # a writer of a later session continues the numbering
    third = PartWriter(tmp_path, TARGETS).write([_row(3)])
    assert part_files(tmp_path)[0] == third


def test_the_folder_reads_as_one_table_with_every_column_of_every_part(tmp_path: Path) -> None:
    """A column that appears in a later part (gains of SOF-PD rows after PD rows, metrics
    after a failed run) is in the table pyarrow reads from the folder (as
    pandas.read_parquet(folder) does); older parts give null there."""
    import pyarrow.parquet as pq

    w = PartWriter(tmp_path, TARGETS)
    w.write([_row(0, status="failed")])  # no metrics at all
    w.write([_row(1, "pd", l2=0.5, steps=200)])
    w.write([_row(2, l2=0.25, steps=200, kp_range_max_1=600.0, saturated=False)])
    table = pq.read_table(tmp_path / RESULTS)
    assert table.num_rows == 3
    assert table.column_names[:7] == [
        "run_id", "point", "run", "plant.payload", "status", "error", "completed",
    ]  # fmt: skip
    rows = {r["run_id"]: r for r in table.to_pylist()}
    assert rows["r00002-sofpd"]["kp_range_max_1"] == 600.0
    assert rows["r00001-pd"]["kp_range_max_1"] is None and rows["r00001-pd"]["l2"] == 0.5
    assert rows["r00000-sofpd"]["l2"] is None and rows["r00000-sofpd"]["status"] == "failed"
    types = {f.name: str(f.type) for f in table.schema}
    assert types["steps"] == "int64" and types["saturated"] == "bool"
    assert types["point"] == "int64" and types["error"] == "string"


def test_pandas_reads_the_folder(tmp_path: Path) -> None:
    import pandas  # a test dependency: the docs promise pandas reads the dataset

    w = PartWriter(tmp_path, TARGETS)
    w.write([_row(0, status="failed")])
    w.write([_row(1, l2=0.5)])
    frame = pandas.read_parquet(tmp_path / RESULTS)
    assert sorted(frame["run_id"]) == ["r00000-sofpd", "r00001-sofpd"]
    assert "l2" in frame.columns


def test_a_value_of_another_type_than_its_column_does_not_break_the_part(tmp_path: Path) -> None:
    w = PartWriter(tmp_path, TARGETS)
    w.write([_row(0, l2=0.5, note="a")])
    w.write([_row(1, l2="not a number", note=3)])
    rows = read_results(tmp_path)
    assert rows[1]["l2"] is None and rows[1]["note"] == "3"


def test_a_workers_batch_table_is_written_in_the_folders_schema(tmp_path: Path) -> None:
    """A batch comes as the worker typed it (rows_table: each column by its first
    non-null value); the part takes the folder's types and order."""
    first = rows_table([_row(0, steps=200, gain=None)])
    assert str(first.schema.field("gain").type) == "null"  # no value: no type yet
    w = PartWriter(tmp_path, TARGETS)
    w.write_table(first)
    assert "gain" not in w.schema.names
    # int steps in the folder: 2.5 does not fit (null); gain gets its type here;
    # an int in the float column is a float; a column the batch lacks is null
    w.write_table(rows_table([_row(1, steps=2.5, gain=3, **{"plant.payload": 1})]))
    w.write_table(rows_table([{"run_id": "r00002-sofpd", "point": 2, "run": "sofpd"}]))
    rows = read_results(tmp_path)
    assert [r["steps"] for r in rows] == [200, None, None]
    assert [r["gain"] for r in rows] == [None, 3, None]
    assert rows[1]["plant.payload"] == 1.0 and isinstance(rows[1]["plant.payload"], float)
    assert rows[2]["status"] is None
    import pyarrow.parquet as pq

    types = {f.name: str(f.type) for f in pq.read_schema(part_files(tmp_path)[0])}
    assert types["steps"] == "int64" and types["gain"] == "int64"
    assert types["plant.payload"] == "double" and types["completed"] == "bool"


def test_read_keeps_the_newest_row_of_a_run_and_reads_only_the_columns_asked(
    tmp_path: Path,
) -> None:
    w = PartWriter(tmp_path, TARGETS)
    w.write([_row(0, status="failed"), _row(1, l2=1.0)])
    w.write([_row(0, l2=2.0)])  # the failed run, run again
    assert [(r["run_id"], r["status"]) for r in read_results(tmp_path)] == [
        ("r00000-sofpd", "ok"),
        ("r00001-sofpd", "ok"),
    ]
    cols = read_columns(tmp_path, ["l2", "no_such_column"])
    assert set(cols) == {"run_id", "l2", "no_such_column"}
    assert sorted(zip(cols["run_id"], cols["l2"], strict=True)) == [
        ("r00000-sofpd", 2.0),
        ("r00001-sofpd", 1.0),
    ]
    assert cols["no_such_column"] == [None, None]


def test_resume_mask_counts_recorded_runs_and_with_retry_only_the_ok_ones(
    tmp_path: Path,
) -> None:
    spec = _spec(runs=["sofpd"])
    table = RunTable(spec)
    assert done_mask(tmp_path, table) == bytearray(12)
    w = PartWriter(tmp_path, spec.targets)
    w.write([_row(0), _row(3, status="failed")])
    w.write([{**_row(5), "run_id": "x-from-elsewhere"}])
    mask = done_mask(tmp_path, table)
    assert [i for i, d in enumerate(mask) if d] == [0, 3]
    retry = done_mask(tmp_path, table, retry_failed=True)
    assert [i for i, d in enumerate(retry) if d] == [0]
    # a hidden temporary part (a kill during a write) is not a part
    (tmp_path / RESULTS / ".part-99999990.parquet.tmp").write_bytes(b"PAR1")
    assert done_mask(tmp_path, table) == mask


def test_a_folder_of_the_one_file_layout_moves_to_parts(tmp_path: Path) -> None:
    lines = [json.dumps(_row(i, l2=0.1 * i)) for i in range(3)]
    (tmp_path / "rows.jsonl").write_text("\n".join(lines) + "\n" + lines[0][:20])  # torn
    (tmp_path / RESULTS).write_bytes(b"an old results.parquet file")
    assert migrate_rows(tmp_path, TARGETS)
    assert [r["run_id"] for r in read_results(tmp_path)] == [f"r0000{i}-sofpd" for i in range(3)]
    assert not (tmp_path / "rows.jsonl").exists()
    assert not migrate_rows(tmp_path, TARGETS)


# ---------------------------------------------------------------------- runs and batches
@pytest.mark.parametrize(
    "over",
    [
        {},
        {
            "mode": "list",
            "parameters": [
                {"target": "plant.payload", "values": [0.0, 0.5, 1.0]},
                {"target": "plant.friction_scale", "range": {"start": 0.5, "stop": 1.5, "num": 3}},
            ],
        },
        {
            "runs": ["sofpd"],
            "parameters": [
                {"target": "plant.payload", "values": [0.0, 1.0]},
                {"target": "controller.k_pu", "values": [900.0, 1100.0, 1300.0]},
            ],
        },
        {
            "mode": "random",
            "samples": 7,
            "seed": 3,
            "parameters": [
                {"target": "plant.payload", "distribution": "uniform", "low": 0.0, "high": 2.0},
                {"target": "plant.friction_scale", "values": [0.9, 1.1]},
            ],
        },
    ],
)
def test_run_table_equals_expand(over: dict[str, Any]) -> None:
    spec = _spec(**over)
    table = RunTable(spec)
    runs = expand(spec)
    assert len(table) == len(runs)
    assert [table[i] for i in range(len(table))] == runs
    assert [table.index(r["run_id"]) for r in runs] == list(range(len(runs)))
    assert table.index("r99999-sofpd") is None and table.index("r00000-pid") is None
    assert table.index("nope") is None and table.index(None) is None


def test_batch_sizes_follow_the_measured_cost_and_shrink_at_the_end() -> None:
    cost = _CostEstimate(batch_seconds=2.0)
    assert cost.size(unsubmitted=10_000, window=4) == 1  # nothing measured yet
    cost.add([0.05] * 9 + [3.0])  # one slow run
    assert cost.size(unsubmitted=10_000, window=4) == 40  # 2 s / median 50 ms
    assert cost.size(unsubmitted=100, window=4) == 25  # a quarter of what is left
    assert cost.size(unsubmitted=3, window=4) == 1
    cost.add([5.0] * 20)  # runs got long: one per task
    assert cost.size(unsubmitted=10_000, window=4) == 1
    cheap = _CostEstimate(batch_seconds=2.0)
    cheap.add([1e-4] * 50)  # 20 000 runs would be 2 s: the cap holds
    assert cheap.size(unsubmitted=10**6, window=4) == MAX_BATCH_RUNS


def test_a_task_carries_index_ranges_whose_runs_are_the_tables() -> None:
    # what a batch task sends through the scheduler: a few integers, not run entries
    # (the scheduler keeps its last 1000 messages to each worker)
    assert index_ranges([]) == []
    assert index_ranges([7]) == [(7, 8)]
    assert index_ranges([0, 1, 2, 5, 6, 9]) == [(0, 3), (5, 7), (9, 10)]
    pending = [i for i in range(5000) if i % 997]  # a resumed sweep: a few runs done
    ranges = index_ranges(pending)
    assert [i for a, b in ranges for i in range(a, b)] == pending
    assert len(pickle.dumps(ranges)) < 200
    table = RunTable(_spec())
    again = pickle.loads(pickle.dumps(table))
    assert [again[i] for i in range(len(table))] == [table[i] for i in range(len(table))]
