"""``h2a inspect``: a shard's schema, rows and column summary, a run's funnel, rendered samples.

Queries run through DuckDB over Arrow tables read with pyarrow (so S3 works without DuckDB
extensions).
"""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import duckdb
import numpy as np
import pyarrow as pa
from tqdm import tqdm

from human2afford.geometry import matrix_from_quat, project
from human2afford.media import decode_mask, decode_rgb
from human2afford.storage import Storage, StorageOptions
from manifests import ManifestStore

AXIS_COLOURS = ((255, 60, 60), (60, 220, 60), (70, 120, 255))  # gripper x, y, z in RGB


def _is_plain(t: pa.DataType) -> bool:
    return not (pa.types.is_binary(t) or pa.types.is_large_binary(t) or pa.types.is_nested(t))


def _is_number_list(t: pa.DataType) -> bool:
    return (pa.types.is_list(t) or pa.types.is_fixed_size_list(t)) and (pa.types.is_floating(t.value_type) or pa.types.is_integer(t.value_type)
                                    or pa.types.is_boolean(t.value_type))


def _query(sql: str, **tables: pa.Table) -> pa.Table:
    con = duckdb.connect()
    for name, table in tables.items():
        con.register(name, table)
    return con.sql(sql).to_arrow_table()


def summarize_table(table: pa.Table) -> list[dict]:
    """Per column: type, nulls, and min/max/mean (numbers) or distinct count (strings)."""
    out = []
    for field in table.schema:
        col = f'"{field.name}"'
        info = {"column": field.name, "type": str(field.type)}
        if pa.types.is_integer(field.type) or pa.types.is_floating(field.type):
            r = _query(f"SELECT count(*) - count({col}) AS nulls, min({col}) AS min, max({col}) AS max, "
                       f"avg({col}) AS mean FROM t", t=table).to_pylist()[0]
        elif pa.types.is_string(field.type):
            r = _query(f"SELECT count(*) - count({col}) AS nulls, count(DISTINCT {col}) AS distinct_values "
                       f"FROM t", t=table).to_pylist()[0]
        elif pa.types.is_binary(field.type):
            r = _query(f"SELECT count(*) - count({col}) AS nulls, avg(octet_length({col})) AS mean_bytes FROM t",
                       t=table).to_pylist()[0]
        else:
            r = _query(f"SELECT count(*) - count({col}) AS nulls, avg(len({col})) AS mean_len FROM t",
                       t=table).to_pylist()[0]
        info.update({k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()})
        out.append(info)
    return out


def inspect_file(table: pa.Table, uri: str, rows: int) -> dict:
    plain = [f.name for f in table.schema if _is_plain(f.type) or _is_number_list(f.type)]
    return {
        "file": uri,
        "rows": table.num_rows,
        "schema": [{"name": f.name, "type": str(f.type), "nullable": f.nullable} for f in table.schema],
        "summary": summarize_table(table),
        "first_records": table.select(plain).slice(0, rows).to_pylist(),
    }


def format_file_report(rep: dict) -> str:
    lines = [f"{rep['file']}: {rep['rows']} rows", "", "schema:"]
    lines += [f"  {c['name']:<22} {c['type']}{'' if c['nullable'] else ' not null'}" for c in rep["schema"]]
    lines += ["", "summary:"]
    for s in rep["summary"]:
        extras = "  ".join(f"{k}={v}" for k, v in s.items() if k not in ("column", "type"))
        lines.append(f"  {s['column']:<22} {extras}")
    lines += ["", f"first {len(rep['first_records'])} records (binary columns left out):"]
    for r in rep["first_records"]:
        lines.append("  " + json.dumps(_short(r), default=str))
    return "\n".join(lines)


def _short(record: dict) -> dict:
    out = {}
    for k, v in record.items():
        if isinstance(v, list) and len(v) > 8:
            out[k] = [round(x, 4) if isinstance(x, float) else x for x in v[:8]] + [f"... {len(v)} items"]
        elif isinstance(v, float):
            out[k] = round(v, 5)
        elif isinstance(v, list):
            out[k] = [round(x, 5) if isinstance(x, float) else x for x in v]
        else:
            out[k] = v
    return out


def run_funnel(out_uri: str, storage: Storage) -> dict:
    """Funnel per stage with reject reasons (counts) and times, from the run index."""
    manifest = ManifestStore(out_uri, storage)
    index = manifest.read_run_index()
    if index is None:
        raise FileNotFoundError(f"{out_uri} has no manifests/run.json (not a finished h2a run)")
    entries = index["entries"]
    funnel_t = pa.Table.from_pylist([{k: e[k] for k in ("stage", "records_in", "records_out", "rejected", "seconds")}
                                     for e in entries]) if entries else None
    stages = []
    if funnel_t is not None:
        stages = _query("SELECT stage, sum(records_in) AS records_in, sum(records_out) AS records_out, "
                        "sum(rejected) AS rejected, round(sum(seconds), 3) AS seconds, count(*) AS shards "
                        "FROM f GROUP BY stage", f=funnel_t).to_pylist()
        order = {e["stage"]: i for i, e in enumerate(entries)}
        stages.sort(key=lambda s: order[s["stage"]])
    rejects = [storage.read_table(e["rejects_uri"]) for e in entries if storage.exists(e["rejects_uri"])]
    rejects = [t for t in rejects if t.num_rows]
    reasons = []
    if rejects:
        reasons = _query("SELECT stage, reason, count(*) AS n FROM r GROUP BY stage, reason ORDER BY n DESC, stage",
                         r=pa.concat_tables(rejects)).to_pylist()
    return {"run": out_uri, "clips": len(index.get("clips", [])), "stages": stages, "reject_reasons": reasons}


def format_funnel_report(rep: dict) -> str:
    lines = [f"run {rep['run']}: {rep['clips']} clips", "",
             f"{'stage':<10} {'in':>6} {'out':>6} {'rejected':>9} {'seconds':>9} {'shards':>7}"]
    for s in rep["stages"]:
        lines.append(f"{s['stage']:<10} {s['records_in']:>6} {s['records_out']:>6} {s['rejected']:>9} "
                     f"{s['seconds']:>9.2f} {s['shards']:>7}")
    if rep["reject_reasons"]:
        lines += ["", "reject reasons:"]
        lines += [f"  {r['n']:>4}  {r['stage']:<10} {r['reason']}" for r in rep["reject_reasons"]]
    return "\n".join(lines)


def render_sample(row: dict) -> np.ndarray:
    """I_p with the mask tinted, the contact point, and the gripper axes (5 cm) drawn at
    contact_xyz: (H, W, 3) uint8 RGB."""
    img = decode_rgb(row["rgb"]).copy()
    mask = decode_mask(row["mask"])
    tint = np.array([40, 200, 255], np.float32)
    img[mask] = (0.55 * img[mask] + 0.45 * tint).astype(np.uint8)
    k = (row["fx"], row["fy"], row["cx"], row["cy"])
    origin = np.asarray(row["contact_xyz"], np.float64)
    rot = matrix_from_quat(np.asarray(row["contact_quat_wxyz"]))
    o_uv = project(origin, *k)
    for axis in range(3):
        tip = project(origin + 0.05 * rot[:, axis], *k)
        cv2.arrowedLine(img, tuple(np.rint(o_uv).astype(int)), tuple(np.rint(tip).astype(int)),
                        AXIS_COLOURS[axis], 2, cv2.LINE_AA, tipLength=0.2)
    u, v = np.rint(row["contact_uv"]).astype(int)
    cv2.circle(img, (int(u), int(v)), 5, (255, 0, 255), -1, cv2.LINE_AA)
    cv2.circle(img, (int(u), int(v)), 7, (255, 255, 255), 1, cv2.LINE_AA)
    label = f"{row['finger_pair']} ({row['hand_side']})  {row.get('instruction', '')}"
    cv2.putText(img, label, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def render_rows(table: pa.Table, out_dir: str, limit: int | None = None) -> list[str]:
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    rows = table.slice(0, limit).to_pylist() if limit else table.to_pylist()
    paths = []
    for row in tqdm(rows, desc="render", unit="sample", disable=len(rows) < 20):
        path = str(Path(out_dir) / f"{row['sample_id']}.png")
        cv2.imwrite(path, cv2.cvtColor(render_sample(row), cv2.COLOR_RGB2BGR))
        paths.append(path)
    return paths


def _dataset_table(out_uri: str, storage: Storage) -> pa.Table:
    files = ManifestStore(out_uri, storage).dataset_files()
    tables = [storage.read_table(f) for f in files]
    return pa.concat_tables(tables) if tables else pa.table({})


def render_run(out_uri: str, out_dir: str, limit: int | None = 12) -> list[str]:
    storage = Storage()
    table = _dataset_table(out_uri, storage)
    return render_rows(table, out_dir, limit) if table.num_rows else []


def inspect_path(path: str, rows: int = 3, render_dir: str | None = None, as_json: bool = False,
                 s3_endpoint: str | None = None) -> str:
    storage = Storage(StorageOptions(s3_endpoint=s3_endpoint))
    if path.endswith(".parquet"):
        if not storage.exists(path):
            raise FileNotFoundError(f"{path}: no such file")
        table = storage.read_table(path)
        rep = inspect_file(table, path, rows)
        if render_dir and "contact_quat_wxyz" in table.column_names:
            rep["rendered"] = render_rows(table, render_dir)
        text = format_file_report(rep) + (f"\n\nrendered {len(rep['rendered'])} PNGs into {render_dir}"
                                          if rep.get("rendered") is not None else "")
        return json.dumps(rep, default=str, indent=1) if as_json else text
    rep = run_funnel(path.rstrip("/"), storage)
    if render_dir:
        table = _dataset_table(path.rstrip("/"), storage)
        rep["rendered"] = render_rows(table, render_dir) if table.num_rows else []
    text = format_funnel_report(rep) + (f"\n\nrendered {len(rep['rendered'])} PNGs into {render_dir}"
                                        if render_dir else "")
    return json.dumps(rep, default=str, indent=1) if as_json else text


