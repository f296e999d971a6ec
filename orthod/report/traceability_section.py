"""The report's traceability table: software, files with their hashes, devices, conditions.

From results.json's ``meta`` (:mod:`orthod.traceability`), or, for a run
analysed before it was recorded, the same rebuilt from campaign.yaml and
events.jsonl (:func:`run_meta`).
"""

from __future__ import annotations

from orthod.report.markup import e, fmt, table
from orthod.report.run import RunData
from orthod.traceability import traceability


def run_meta(run: RunData) -> dict:
    """results.json's ``meta``, or the same rebuilt from campaign.yaml and events.jsonl."""
    meta = (run.results or {}).get("meta")
    if isinstance(meta, dict):
        return meta
    start = next((ev for ev in run.events if ev.get("event") == "start"), {})
    return traceability(
        run.campaign,
        campaign_file=start.get("campaign_file"),
        bench_file=start.get("bench_file"),
        started_utc=run.status.started,
        ended_utc=run.status.ended,
    )


def _device_lines(dev: dict) -> list[list[str]]:
    rows: list[list[str]] = []
    kind = dev.get("kind", "—")
    if kind == "simulated":
        s = dev.get("sensors") or {}
        rows.append(
            [
                "devices",
                e(
                    f"simulated bench, seed {dev.get('seed')}: sensors {s.get('model')} "
                    f"(noise {fmt(s.get('noise_sd_mm'), '.3g', 1000)} µm per read), encoders "
                    f"{fmt((dev.get('encoders') or {}).get('resolution_mm'), '.3g', 1000)} µm"
                ),
            ]
        )
        return rows
    if kind != "hardware":
        return [["devices", e(kind)]]
    s = dev.get("sensors")
    if s:
        parts = []
        for name, ch in (s.get("channels") or {}).items():
            ident = ", ".join(
                f"{k} {ch[k]}"
                for k in ("make", "serial", "certificate", "calibrated_on")
                if ch.get(k)
            )
            parts.append(
                f"{name}: ch {ch.get('channel')} {ch.get('model') or ''} "
                f"{fmt(ch.get('mm_per_volt'), '.6g')} mm/V, offset {fmt(ch.get('offset_mm'), '.6g')} mm, "
                f"sign {ch.get('sign'):+d}" + (f" ({ident})" if ident else "")
            )
        rows.append(
            [
                "sensors",
                e(f"{s.get('driver')} on {s.get('port')}, device {s.get('device_id')}: ")
                + "<br>".join(e(p) for p in parts),
            ]
        )
    enc = dev.get("encoders")
    if enc:
        ids = "; ".join(
            f"{ax}: " + ", ".join(f"{k} {v}" for k, v in ident.items())
            for ax, ident in (enc.get("axes") or {}).items()
            if ident
        )
        rows.append(
            [
                "encoders",
                e(
                    f"{enc.get('driver')} on {enc.get('port')}"
                    + (f", device {enc['device_id']}" if enc.get("device_id") else "")
                    + (f", {enc['counts_per_mm']} counts/mm" if enc.get("counts_per_mm") else "")
                    + (f" ({ids})" if ids else "")
                ),
            ]
        )
    st = dev.get("stage")
    if st:
        ident = ", ".join(f"{k} {st[k]}" for k in ("make", "model", "serial") if st.get(k))
        rows.append(
            [
                "stage",
                e(f"{st.get('driver')} on {st.get('port')}" + (f" ({ident})" if ident else "")),
            ]
        )
    return rows


def traceability_html(run: RunData) -> str:
    """The traceability table: orthod's version, campaign and bench files, devices, conditions, run."""
    meta = run_meta(run)
    camp = meta.get("campaign") or {}
    bench = meta.get("bench") or {}
    cond = meta.get("conditions") or {}
    runinfo = meta.get("run") or {}

    def file_cell(rec: dict) -> str:
        if rec.get("file"):
            return (
                e(f"{rec.get('name')} — {rec['file']}, SHA-256 ")
                + f"<code>{e(rec.get('sha256'))}</code>"
            )
        return e(f"{rec.get('name')} (inline or not recorded)")

    rows = [
        ["orthod", e(meta.get("orthod_version", "—"))],
        ["campaign", file_cell(camp)],
        [
            "bench",
            file_cell(bench)
            + (
                f'<br><span class="small">settings SHA-256 <code>{e(bench["settings_sha256"])}</code></span>'
                if bench.get("settings_sha256")
                else ""
            ),
        ],
    ]
    rows += _device_lines(meta.get("devices") or {})
    labels = {
        "stage": "stage under test",
        "artifact": "artifact",
        "operator": "operator",
        "location": "location",
        "temperature_c": "temperature",
        "humidity_pct": "humidity",
        "notes": "notes",
    }
    for key, label in labels.items():
        v = cond.get(key)
        if v is None:
            if key in ("operator", "temperature_c"):
                rows.append([label, '<span class="small">not given (campaign meta)</span>'])
            continue
        unit = {"temperature_c": " °C", "humidity_pct": " %"}.get(key, "")
        rows.append([label, e(f"{v}{unit}")])
    for k, v in (cond.get("labels") or {}).items():
        rows.append([e(k), e(v)])
    rows.append(["run started (UTC)", e(runinfo.get("started_utc") or run.status.started or "—")])
    rows.append(["run ended (UTC)", e(runinfo.get("ended_utc") or run.status.ended or "—")])
    rows.append(["run directory", e(run.run_dir.name)])
    return table(["", ""], rows, "kv traceability")
