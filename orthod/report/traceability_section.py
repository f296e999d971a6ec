"""The report's traceability table: software, files with their hashes, devices, conditions.

From results.json's ``meta`` (:class:`orthod.traceability.RunMeta`), or, for a run
analysed before it was recorded, the same rebuilt from campaign.yaml and
events.jsonl (:func:`orthod.report.run.run_meta`).
"""

from __future__ import annotations

from orthod.report.markup import e, fmt, table
from orthod.report.run import RunData
from orthod.traceability import Devices, FileRef

#: (label, the conditions' field, unit) in the order the table lists them
_CONDITIONS = (
    ("stage under test", "stage", ""),
    ("artifact", "artifact", ""),
    ("operator", "operator", ""),
    ("location", "location", ""),
    ("temperature", "temperature_c", " °C"),
    ("humidity", "humidity_pct", " %"),
    ("notes", "notes", ""),
)


def _device_lines(dev: Devices) -> list[list[str]]:
    rows: list[list[str]] = []
    kind = dev.kind if dev.kind is not None else "—"
    if kind == "simulated":
        s = dev.sensors
        enc = dev.encoders
        rows.append(
            [
                "devices",
                e(
                    f"simulated bench, seed {dev.seed}: sensors {s.model if s else None} "
                    f"(noise {fmt(s.noise_sd_mm if s else None, '.3g', 1000)} µm per read), "
                    f"encoders {fmt(enc.resolution_mm if enc else None, '.3g', 1000)} µm"
                ),
            ]
        )
        return rows
    if kind != "hardware":
        return [["devices", e(kind)]]
    s = dev.sensors
    if s is not None:
        parts = []
        for name, ch in s.channels.items():
            ident = ", ".join(
                f"{k} {v}"
                for k, v in (
                    ("make", ch.make),
                    ("serial", ch.serial),
                    ("certificate", ch.certificate),
                    ("calibrated_on", ch.calibrated_on),
                )
                if v
            )
            parts.append(
                f"{name}: ch {ch.channel} {ch.model or ''} "
                f"{fmt(ch.mm_per_volt, '.6g')} mm/V, offset {fmt(ch.offset_mm, '.6g')} mm, "
                f"sign {ch.sign:+d}" + (f" ({ident})" if ident else "")
            )
        rows.append(
            [
                "sensors",
                e(f"{s.driver} on {s.port}, device {s.device_id}: ")
                + "<br>".join(e(p) for p in parts),
            ]
        )
    enc = dev.encoders
    if enc is not None:
        ids = "; ".join(
            f"{ax}: " + ", ".join(f"{k} {v}" for k, v in ident.items())
            for ax, ident in enc.axes.items()
            if ident
        )
        rows.append(
            [
                "encoders",
                e(
                    f"{enc.driver} on {enc.port}"
                    + (f", device {enc.device_id}" if enc.device_id else "")
                    + (f", {enc.counts_per_mm} counts/mm" if enc.counts_per_mm else "")
                    + (f" ({ids})" if ids else "")
                ),
            ]
        )
    st = dev.stage
    if st is not None:
        ident = ", ".join(
            f"{k} {v}"
            for k, v in (("make", st.make), ("model", st.model), ("serial", st.serial))
            if v
        )
        rows.append(
            [
                "stage",
                e(f"{st.driver} on {st.port}" + (f" ({ident})" if ident else "")),
            ]
        )
    return rows


def _file_cell(rec: FileRef) -> str:
    if rec.file:
        return e(f"{rec.name} — {rec.file}, SHA-256 ") + f"<code>{e(rec.sha256)}</code>"
    return e(f"{rec.name} (inline or not recorded)")


def traceability_html(run: RunData) -> str:
    """The traceability table: orthod's version, campaign and bench files, devices, conditions, run."""
    meta = run.meta
    bench = meta.bench
    cond = meta.conditions
    rows = [
        ["orthod", e(meta.orthod_version if meta.orthod_version is not None else "—")],
        ["campaign", _file_cell(meta.campaign)],
        [
            "bench",
            _file_cell(bench)
            + (
                f'<br><span class="small">settings SHA-256 <code>{e(bench.settings_sha256)}</code></span>'
                if bench.settings_sha256
                else ""
            ),
        ],
    ]
    rows += _device_lines(meta.devices)
    for label, key, unit in _CONDITIONS:
        v = getattr(cond, key)
        if v is None:
            if key in ("operator", "temperature_c"):
                rows.append([label, '<span class="small">not given (campaign meta)</span>'])
            continue
        rows.append([label, e(f"{v}{unit}")])
    for k, v in cond.labels.items():
        rows.append([e(k), e(v)])
    rows.append(["run started (UTC)", e(meta.run.started_utc or run.status.started or "—")])
    rows.append(["run ended (UTC)", e(meta.run.ended_utc or run.status.ended or "—")])
    rows.append(["run directory", e(run.run_dir.name)])
    return table(["", ""], rows, "kv traceability")
