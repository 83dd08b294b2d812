"""``rfidloc calibrate``: a site's RF model fitted from logs of reads at known positions.

The logs are read by :mod:`rfidloc.logs` (the formats ``rfidloc replay`` reads) and their
ground truth aligned by source file; every read becomes one entry of a
:class:`rfidloc.core.calibration.Survey`: its distance and off-boresight angle from the
antenna (the antenna posed by the site, on its robot's true pose for a robot-mounted
reader; the tag at its true world position; both in the floor plane, as the estimators
see them), its antenna, tag, channel, RSSI and phase. A *position* (the k-fold's unit) is
one file of one log: one truth epoch. Reads that cannot be placed are counted by reason.

The fit and its measurements are :func:`rfidloc.core.calibration.calibrate` (or
:func:`~rfidloc.core.calibration.calibrate_offsets` with ``--offsets-only``). The report is
JSON rows ``{scenario, entity, kind, metric, unit, value}`` as ``rfidloc eval`` writes;
``--out`` writes the site document with the fitted model merged in.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from rfidloc import wire
from rfidloc.core import calibration as cal
from rfidloc.core.angles import wrap_angle
from rfidloc.core.residual_field import ResidualField
from rfidloc.logs import LogError, LogItem, read_log, site_reader_id
from rfidloc.logs.truth import load_truth, truth_messages, with_truth
from rfidloc.sites import AntennaSpec, ReaderSpec, Site, dump_site, load_site

KIND = "rssi_model"
Progress = Callable[[str], None]
Row = dict[str, Any]


class CalibrationError(ValueError):
    """Input that cannot be calibrated from; the message names what is wrong."""


# ------------------------------------------------------------------ logs -> survey


@dataclass
class ReadAttempts:
    """Read/no-read attempts of a robot's UHF readers: one row per (round, known tag)."""

    tag_xy: list[tuple[float, float]] = field(default_factory=list)  # robot frame
    antenna: list[int] = field(default_factory=list)  # index in the filter's antennas
    tx_power_dbm: list[float] = field(default_factory=list)
    read: list[bool] = field(default_factory=list)
    tag: list[int] = field(default_factory=list)  # index in ``tags``
    tags: dict[str, int] = field(default_factory=dict)  # EPC -> index


@dataclass
class SurveyBuild:
    """The survey of the logs, what could not be placed, and read/no-read attempts."""

    survey: cal.Survey
    drops: Counter[str]
    attempts: dict[str, ReadAttempts]
    position_names: list[str]


def _uhf_antennas(site: Site) -> list[tuple[ReaderSpec, AntennaSpec]]:
    return [(r, a) for r in site.readers if r.band == "uhf" for a in r.antennas]


def _filter_antenna_index(site: Site, robot_id: str) -> dict[tuple[str, int], int]:
    """Index of each (reader, port) in the robot's UHF filter (its readers in site order)."""
    pairs = [
        (r.id, a.port)
        for r in site.readers
        if r.robot == robot_id and r.band == "uhf"
        for a in r.antennas
    ]
    return {p: i for i, p in enumerate(pairs)}


def _compose(
    frame: tuple[float, float, float], local: tuple[float, float, float]
) -> tuple[float, float, float]:
    x, y, th = frame
    c, s = math.cos(th), math.sin(th)
    return x + c * local[0] - s * local[1], y + s * local[0] + c * local[1], th + local[2]


def survey_from_logs(site: Site, logs: Sequence[tuple[str, list[LogItem]]]) -> SurveyBuild:
    """Every read of the logs (each a list of items with its truth merged in time order)
    placed by the site and the truth (module docstring)."""
    pairs = _uhf_antennas(site)
    antennas = [(r.id, a.port) for r, a in pairs]
    placed = {(r.id, a.port): (r, a, i) for i, (r, a) in enumerate(pairs)}
    uhf_readers = {r.id for r, _ in pairs}
    tags: dict[str, int] = {}
    positions: dict[tuple[int, str], int] = {}
    # per read: antenna x, y, boresight, tag x, y, antenna, tag, channel, rssi, phase, position
    rows: list[tuple[float, ...]] = []
    drops: Counter[str] = Counter()
    attempts: dict[str, ReadAttempts] = {}
    trackers = {r.id for r in site.robots if r.estimator("uhf_tag_pf")}
    for log_no, (_, items) in enumerate(logs):
        truth: dict[str, wire.Truth] = {}
        for item in items:
            msg = item.message
            if isinstance(msg, wire.Truth):
                truth[msg.entity_id] = msg
                continue
            for rnd in item.rounds():
                where = placed.get((rnd.reader_id, rnd.antenna))
                if where is None:
                    reason = "unknown_antenna" if rnd.reader_id in uhf_readers else "unknown_reader"
                    drops[reason] += len(rnd.reads)
                    continue
                reader, antenna, index = where
                mount = (antenna.pose.x, antenna.pose.y, antenna.boresight_rad)
                robot_pose: tuple[float, float, float] | None = None
                if reader.robot is not None:
                    rt = truth.get(reader.robot)
                    if rt is None:
                        drops["no_robot_truth"] += len(rnd.reads)
                        continue
                    robot_pose = (rt.x, rt.y, rt.theta or 0.0)
                    ax, ay, bore = _compose(robot_pose, mount)
                else:
                    ax, ay, bore = mount
                pos_key = (log_no, item.source)
                position = positions.setdefault(pos_key, len(positions))
                for read in rnd.reads:
                    tt = truth.get(read.epc)
                    if tt is None or tt.kind != "tag":
                        drops["no_tag_truth"] += 1
                        continue
                    if read.rssi_dbm is None:
                        drops["no_rssi"] += 1
                        continue
                    if tt.x == ax and tt.y == ay:
                        drops["tag_on_antenna"] += 1
                        continue
                    rows.append(
                        (
                            ax, ay, bore, tt.x, tt.y, index, tags.setdefault(read.epc, len(tags)),
                            math.nan if read.channel_mhz is None else read.channel_mhz,
                            read.rssi_dbm,
                            math.nan if read.phase_rad is None else read.phase_rad,
                            position,
                        )
                    )  # fmt: skip
                if (
                    robot_pose is not None
                    and reader.robot in trackers
                    and rnd.tx_power_dbm is not None
                ):
                    _add_attempts(site, reader, antenna.port, robot_pose, rnd, truth, attempts)
    n = len(rows)
    arr = np.array(rows, dtype=float).reshape(n, 11)
    ax, ay, bore, tx, ty = arr[:, :5].T
    phase = arr[:, 9]
    survey = cal.Survey(
        distance_m=np.hypot(tx - ax, ty - ay),
        angle_rad=np.asarray(wrap_angle(np.arctan2(ty - ay, tx - ax) - bore), dtype=float),
        antenna=arr[:, 5].astype(np.int64),
        tag=arr[:, 6].astype(np.int64),
        channel_mhz=arr[:, 7].copy(),
        rssi_dbm=arr[:, 8].copy(),
        position=arr[:, 10].astype(np.int64),
        antennas=tuple(antennas),
        tags=tuple(tags),
        phase_rad=phase if np.any(np.isfinite(phase)) else None,
        tag_bearing_rad=np.arctan2(ay - ty, ax - tx),
        tag_xy=np.column_stack([tx, ty]),
    )
    names = [f"{k[1]}" for k in positions]
    return SurveyBuild(survey, drops, attempts, names)


def _add_attempts(
    site: Site,
    reader: ReaderSpec,
    port: int,
    robot_pose: tuple[float, float, float],
    rnd: wire.ReadRound,
    truth: dict[str, wire.Truth],
    attempts: dict[str, ReadAttempts],
) -> None:
    """A round at a known power is an attempt on every tag with a true world position."""
    assert reader.robot is not None
    index = _filter_antenna_index(site, reader.robot)[(reader.id, port)]
    seen = {r.epc for r in rnd.reads}
    rx, ry, rth = robot_pose
    c, s = math.cos(rth), math.sin(rth)
    acc = attempts.setdefault(reader.robot, ReadAttempts())
    for entity, tt in truth.items():
        if tt.kind != "tag" or "/" in entity:
            continue
        dx, dy = tt.x - rx, tt.y - ry
        acc.tag_xy.append((c * dx + s * dy, -s * dx + c * dy))
        acc.antenna.append(index)
        acc.tx_power_dbm.append(float(rnd.tx_power_dbm or 0.0))
        acc.read.append(entity in seen)
        acc.tag.append(acc.tags.setdefault(entity, len(acc.tags)))


def read_logs(
    paths: Sequence[str | Path], truth_path: str | Path, site: Site, fmt: str | None
) -> tuple[list[tuple[str, list[LogItem]]], Counter[str], list[dict[str, object]]]:
    """Each LOG read with ``rfidloc.logs`` and its truth merged in; the log readers' drops
    and summaries."""
    doc = load_truth(truth_path)
    reader_id = site_reader_id(site)  # one reader: the log's is that one
    out: list[tuple[str, list[LogItem]]] = []
    drops: Counter[str] = Counter()
    summaries: list[dict[str, object]] = []
    for path in paths:
        log = read_log(path, fmt, reader_id=reader_id)
        truths = truth_messages(doc, log, site)
        log.notes += truths.notes
        if truths.missing:
            drops["no_truth_for_file"] += len(truths.missing)
        out.append((log.name, with_truth(log, truths)))
        drops.update(log.drops.counts)
        summaries.append(log.summary())
    return out, drops, summaries


# ------------------------------------------------------------------ previous model, merge


def previous_calibration(site: Site) -> cal.RssiCalibration:
    """The site's current RSSI model, as the offsets-only refit starts from it."""
    models = {r.id: r.rssi_model for r in site.readers if r.rssi_model is not None}
    antenna = {(r.id, a.port): a.gain_offset_db for r in site.readers for a in r.antennas}
    return cal.RssiCalibration(
        models=models, antenna_offsets_db=antenna, tag_offsets_db=dict(site.tag_offsets_db),
        form=cal.ModelForm(), tag_angle_loss=dict(site.tag_angle_loss_db),
        tag_patterns=dict(site.tag_patterns),
    )  # fmt: skip


def merged_site(
    site: Site,
    fitted: cal.RssiCalibration,
    *,
    phase: cal.PhaseFit | None = None,
    read_models: dict[str, cal.ReadModelFit] | None = None,
    fields: Mapping[cal.AntennaKey, ResidualField] | None = None,
) -> Site:
    """The site document with the fitted model merged in (validated as ``serve`` would);
    ``fields``: residual fields to write on their antennas."""
    from rfidloc.estimation import resolve_site

    doc = site.model_dump(mode="json")
    for rdoc in doc["readers"]:
        rid = rdoc["id"]
        if rid in fitted.models:
            rdoc["rssi_model"] = fitted.models[rid].model_dump(mode="json")
        for adoc in rdoc["antennas"]:
            key = (rid, adoc["port"])
            if key in fitted.antenna_offsets_db:
                adoc["gain_offset_db"] = fitted.antenna_offsets_db[key]
            if key in fitted.boresight_offsets_deg:  # fitted from the site's aim: added to it
                total = float(adoc.get("boresight_offset_deg") or 0.0)
                total += fitted.boresight_offsets_deg[key]
                adoc["boresight_offset_deg"] = (total + 180.0) % 360.0 - 180.0
            if fields and key in fields:
                adoc["residual_field"] = fields[key].model_dump(mode="json")
        if phase is not None:
            table = dict(rdoc.get("phase_offsets_rad") or {})
            for (prid, port), offsets in phase.offsets_rad.items():
                if prid == rid:
                    table[str(port)] = (table.get(str(port)) or {}) | {
                        str(f): o for f, o in offsets.items()
                    }
            rdoc["phase_offsets_rad"] = table or None
    doc["tag_offsets_db"] = dict(doc.get("tag_offsets_db") or {}) | fitted.tag_offsets_db
    angle = {epc: t.model_dump(mode="json") for epc, t in fitted.tag_angle_loss.items()}
    doc["tag_angle_loss_db"] = dict(doc.get("tag_angle_loss_db") or {}) | angle
    on_objects = {t.epc for o in site.objects for t in o.tags}  # their axes: object frame
    patterns = {
        epc: p.model_dump(mode="json")
        for epc, p in fitted.tag_patterns.items()
        if epc not in on_objects
    }
    doc["tag_patterns"] = dict(doc.get("tag_patterns") or {}) | patterns
    for robot_id, fit in (read_models or {}).items():
        if not fit.identifiable:
            continue
        rob = next(r for r in doc["robots"] if r["id"] == robot_id)
        est = next(e for e in rob["estimators"] if e["kind"] == "uhf_tag_pf")
        est["params"]["tag_threshold_dbm"] = fit.tag_threshold_dbm
        if fit.reflection_loss_db is not None:
            est["params"]["reflection_loss_db"] = fit.reflection_loss_db
    merged = Site.model_validate(doc)
    resolve_site(merged)
    return merged


# ------------------------------------------------------------------ rows


def fixed_antennas(site: Site) -> list[cal.AntennaKey]:
    """The antennas of the site's fixed (not robot-mounted) UHF readers."""
    return [(r.id, a.port) for r, a in _uhf_antennas(site) if r.robot is None]


def field_rows(
    scenario: str, fields: Mapping[cal.AntennaKey, ResidualField], gain: float
) -> list[Row]:
    """``--residual-field``: the shared hyperparameters, each antenna's variances, mean and
    points, and the log-likelihood gain over the nugget alone."""
    if not fields:
        return []
    f = next(iter(fields.values()))
    rows = [
        _row(scenario, "*", "residual_field_length_scale_m", "m", f.length_scale_m),
        _row(scenario, "*", "residual_field_signal_share", "1", f.signal_share),
        _row(scenario, "*", "residual_field_loglik_gain", "1", gain),
    ]
    for (rid, port), fld in fields.items():
        e = f"{rid}/{port}"
        rows += [
            _row(scenario, e, "residual_field_variance_db2", "dB^2", fld.variance_db2),
            _row(scenario, e, "residual_field_nugget_db2", "dB^2", fld.nugget_db2),
            _row(scenario, e, "residual_field_mean_db", "dB", fld.mean_db),
            _row(scenario, e, "residual_field_points", "points", len(fld.points)),
        ]
    return rows


def _row(scenario: str, entity: str, metric: str, unit: str, value: float) -> Row:
    return {
        "scenario": scenario,
        "entity": entity,
        "kind": KIND,
        "metric": metric,
        "unit": unit,
        "value": None if not math.isfinite(value) else round(float(value), 6),
    }


def model_rows(scenario: str, fitted: cal.RssiCalibration) -> list[Row]:
    """The fitted parameters: per reader P_r(d0), q, sigma, L_D every 10 deg, offsets,
    reflectors."""
    rows: list[Row] = []
    for rid, m in fitted.models.items():
        rows += [
            _row(scenario, rid, "p_r_d0_dbm", "dBm", m.p_r_d0_dbm),
            _row(scenario, rid, "d0_m", "m", m.d0_m),
            _row(scenario, rid, "path_loss_exponent", "1", m.q),
            _row(scenario, rid, "sigma_db", "dB", m.sigma_db),
        ]
        for deg in range(0, 91, 10):
            loss = float(m.angle_loss.loss_db(math.radians(deg)))
            rows.append(_row(scenario, f"{rid}/angle={deg}deg", "angle_loss_db", "dB", loss))
        for f, off in sorted(m.channel_offsets_db.items()):
            rows.append(_row(scenario, f"{rid}/{f:g}MHz", "channel_offset_db", "dB", off))
        for j, refl in enumerate(m.reflectors):
            ent = f"{rid}/reflector={j}"
            rows += [
                _row(scenario, ent, "reflector_distance_m", "m", refl.distance_m),
                _row(scenario, ent, "reflector_normal_azimuth_deg", "deg", refl.normal_azimuth_deg),
                _row(
                    scenario,
                    ent,
                    "reflector_normal_elevation_deg",
                    "deg",
                    refl.normal_elevation_deg,
                ),
                _row(scenario, ent, "reflection_coeff", "1", refl.reflection_coeff),
                _row(scenario, ent, "reflection_phase_rad", "rad", refl.reflection_phase_rad),
            ]
    for (rid, port), off in sorted(fitted.antenna_offsets_db.items()):
        rows.append(_row(scenario, f"{rid}/{port}", "antenna_gain_offset_db", "dB", off))
    for epc, off in sorted(fitted.tag_offsets_db.items()):
        rows.append(_row(scenario, epc, "tag_offset_db", "dB", off))
    for epc, table in sorted(fitted.tag_angle_loss.items()):
        for deg in range(0 if table.symmetric else -90, 91, 10):
            loss = float(table.loss_db(math.radians(deg)))
            rows.append(_row(scenario, f"{epc}/angle={deg}deg", "tag_angle_loss_db", "dB", loss))
    for (rid, port), off in sorted(fitted.boresight_offsets_deg.items()):
        rows.append(_row(scenario, f"{rid}/{port}", "boresight_offset_deg", "deg", off))
    for epc, pattern in sorted(fitted.tag_patterns.items()):
        rows.append(_row(scenario, epc, "tag_pattern_yaw_deg", "deg", pattern.yaw_deg))
        rows.append(_row(scenario, epc, "tag_pattern_scale", "1", pattern.scale))
    return rows


def calibration_rows(
    scenario: str,
    res: cal.CalibrationResult,
    survey: cal.Survey,
    fold_order: cal.FoldOrder = "blocks",
) -> list[Row]:
    """Held-out error (overall, and per tag, fold and channel), the read floor, baseline,
    candidates, contributions, angle bins, parameters."""
    rows = [
        _row(scenario, "*", "heldout_rssi_rmse", "dB", res.nested_rmse_db),
        _row(scenario, "*", "heldout_rssi_rmse_chosen_form", "dB", res.heldout.rmse_db),
        _row(scenario, "*", "baseline_rssi_rmse", "dB", res.baseline.rmse_db),
        _row(scenario, "*", "fit_rssi_rmse", "dB", res.fit_rmse_db),
        _row(scenario, "*", "reads", "reads", res.n_reads),
        _row(scenario, "*", "positions", "positions", res.n_positions),
        _row(scenario, "*", "folds", "folds", res.n_folds),
    ]
    if res.selection == "stack":
        rows += [
            _row(scenario, "*", "heldout_rssi_rmse_selected", "dB", res.nested_best_rmse_db),
            _row(scenario, "*", "heldout_rssi_rmse_chosen_stack", "dB", res.stack_rmse_db),
            *(
                _row(scenario, f"form={label}", "stack_weight", "1", w)
                for label, w in res.stack_weights.items()
            ),
        ]
    for rid, v in res.nested_rmse_by_reader_db.items():
        rows.append(_row(scenario, rid, "heldout_rssi_rmse", "dB", v))
        rows.append(
            _row(scenario, rid, "baseline_rssi_rmse", "dB", res.baseline.rmse_by_reader_db[rid])
        )
    rows.append(_row(scenario, "*", "floor_rssi_rmse", "dB", res.floor_rmse_db))
    if res.nested_prediction is not None:
        folds = cal.position_folds(survey.position, res.n_folds, fold_order)
        for part, values in cal.error_by(survey, res.nested_prediction, folds).items():
            for entity, v in values.items():
                rows.append(_row(scenario, entity, f"heldout_rssi_rmse_by_{part}", "dB", v))
    for label, v in sorted(res.candidates.items()):
        rows.append(_row(scenario, f"form={label}", "candidate_heldout_rssi_rmse", "dB", v))
    for group, v in res.without_group_rmse_db.items():
        term = "tag_angle_loss" if group == "tag_angle" else f"{group}_offsets"
        rows.append(_row(scenario, "*", f"heldout_rssi_rmse_without_{term}", "dB", v))
        rows.append(_row(scenario, term, "offset_contribution", "dB", v - res.heldout.rmse_db))
    for b in res.angle_bins:
        entity = f"{b.reader}/angle=[{b.lo_deg:g},{b.hi_deg:g})deg"
        rows += [
            _row(scenario, entity, "angle_bin_heldout_rmse", "dB", b.rmse_db),
            _row(scenario, entity, "angle_bin_heldout_bias", "dB", b.bias_db),
            _row(scenario, entity, "angle_bin_reads", "reads", b.reads),
        ]
    if res.truncated is not None and res.truncated_calibration is not None:
        rows.append(
            _row(scenario, "*", "heldout_rssi_rmse_truncated_fit", "dB", res.truncated.rmse_db)
        )
        for rid, m in res.truncated_calibration.models.items():
            rows += [
                _row(scenario, rid, "p_r_d0_dbm_truncated_fit", "dBm", m.p_r_d0_dbm),
                _row(scenario, rid, "path_loss_exponent_truncated_fit", "1", m.q),
                _row(scenario, rid, "sigma_db_truncated_fit", "dB", m.sigma_db),
            ]
    return rows + model_rows(scenario, res.calibration)


def offsets_rows(scenario: str, res: cal.OffsetsResult) -> list[Row]:
    """Rows of an offsets-only refit."""
    return [
        *model_rows(scenario, res.calibration),
        *(
            _row(scenario, f"form={label}", "candidate_heldout_rssi_rmse", "dB", v)
            for label, v in sorted(res.candidates.items())
        ),
        _row(scenario, "*", "heldout_rssi_rmse", "dB", res.nested_rmse_db),
        _row(scenario, "*", "heldout_rssi_rmse_chosen_form", "dB", res.heldout.rmse_db),
        _row(scenario, "*", "previous_rssi_rmse", "dB", res.previous_rmse_db),
        _row(scenario, "*", "baseline_rssi_rmse", "dB", res.baseline.rmse_db),
        _row(scenario, "*", "reads", "reads", res.n_reads),
        _row(scenario, "*", "positions", "positions", res.n_positions),
        _row(scenario, "*", "folds", "folds", res.n_folds),
    ]


def phase_rows(scenario: str, fit: cal.PhaseFit) -> list[Row]:
    """Rows of the phase-offset fit."""
    return [
        _row(scenario, "*", "phase_heldout_rms", "rad", fit.heldout_rms_rad),
        _row(scenario, "*", "phase_fit_rms", "rad", fit.fit_rms_rad),
        _row(scenario, "*", "phase_uniform_rms", "rad", cal.UNIFORM_PHASE_RMS_RAD),
        _row(scenario, "*", "phase_reads", "reads", fit.n_reads),
        _row(scenario, "*", "phase_reads_unpredicted", "reads", fit.unpredicted_reads),
    ]


def read_model_rows(scenario: str, robot: str, fit: cal.ReadModelFit) -> list[Row]:
    """Rows of the read/no-read fit of one robot."""
    rows = [
        _row(scenario, robot, "read_model_identifiable", "1", float(fit.identifiable)),
        _row(scenario, robot, "read_attempts", "attempts", fit.attempts),
        _row(scenario, robot, "read_power_levels", "levels", fit.power_levels),
    ]
    if fit.identifiable and fit.tag_threshold_dbm is not None:
        rows.append(_row(scenario, robot, "tag_threshold_dbm", "dBm", fit.tag_threshold_dbm))
        assert fit.disagreement_share is not None
        rows.append(
            _row(scenario, robot, "read_model_disagreement_share", "1", fit.disagreement_share)
        )
    if fit.reflection_loss_db is not None:
        rows.append(_row(scenario, robot, "reflection_loss_db", "dB", fit.reflection_loss_db))
    if fit.read_noise_db is not None:
        rows.append(_row(scenario, robot, "read_noise_db", "dB", fit.read_noise_db))
        near = fit.reflection_candidates_db  # the likelihood's 95 % profile interval
        rows.append(_row(scenario, robot, "reflection_loss_low_db", "dB", min(near)))
        rows.append(_row(scenario, robot, "reflection_loss_high_db", "dB", max(near)))
    return rows


# ------------------------------------------------------------------ the verb


def _truncation_floors(survey: cal.Survey) -> dict[str, float]:
    """Per reader, half an RSSI step below the lowest RSSI logged (what the log can hold)."""
    out: dict[str, float] = {}
    reader = survey.reader_index()
    for i, rid in enumerate(survey.readers):
        v = np.unique(survey.rssi_dbm[reader == i])
        if v.size:
            step = float(np.min(np.diff(v))) if v.size > 1 else 1.0
            out[rid] = float(v[0]) - 0.5 * step
    return out


def _notes(survey: cal.Survey, fitted: cal.RssiCalibration, drops: Counter[str]) -> list[str]:
    notes = []
    for rid in fitted.models:
        terms = fitted.fitted.get(rid, ())
        if "q" not in terms:
            notes.append(f"reader {rid}: one distance only, path-loss exponent kept")
        if "angle_loss" not in terms:
            notes.append(f"reader {rid}: no read off boresight, angle loss kept")
        if "channel_offsets" not in terms:
            notes.append(f"reader {rid}: channel offsets not fitted (no channel or only one)")
        if "antenna_offsets" not in terms:
            notes.append(f"reader {rid}: antenna offsets not fitted (one antenna)")
    if len(fitted.tag_offsets_db) < 2:
        notes.append("tag offsets not fitted (one tag): tags not listed keep 0 dB")
    for reason, n in sorted(drops.items()):
        notes.append(f"{n} reads dropped: {reason}")
    return notes


def run_calibrate(
    logs: Sequence[str],
    *,
    truth: str,
    site_path: str,
    fmt: str | None = None,
    out: str | None = None,
    json_path: str | None = None,
    offsets_only: bool = False,
    folds: int = 5,
    phase_offsets: bool = False,
    truncated: bool = False,
    fold_order: cal.FoldOrder = "blocks",
    refit: Sequence[str] = (),
    localise_heldout: bool = False,
    reflectors: Sequence[str] = ("floor", "wall"),
    reflector_stage: cal.ReflectorStage = "last",
    selection: cal.Selection = "stack",
    geometry: Sequence[str] = ("tag-dipole",),
    tag_angle: Sequence[str] = ("symmetric", "signed"),
    residual_field: bool = False,
    read_model_fit: cal.ReadModelCriterion = "disagreements",
    progress: Progress = lambda _m: None,
) -> int:
    """``rfidloc calibrate``: 0 on success; a bad input raises :class:`CalibrationError`
    (or ``LogError``) naming it."""
    try:
        site = load_site(site_path)
    except (OSError, ValueError) as exc:
        raise CalibrationError(f"site file {site_path}: {exc}") from None
    if folds < 2:
        raise CalibrationError(f"--folds: k-fold needs k >= 2, not {folds}")
    bad = [r for r in reflectors if r not in ("floor", "wall")]
    if bad:
        raise CalibrationError(f"--reflectors: {bad[0]!r} is none of floor, wall (or none)")
    multipath: list[tuple[cal.ReflectorKind, ...]] = [
        ("floor",) if r == "floor" else ("wall",) for r in reflectors
    ]
    bad = [g for g in geometry if g not in GEOMETRY_TERMS]
    if bad:
        raise CalibrationError(
            f"--geometry: {bad[0]!r} is none of tag-dipole, antenna-yaw (or none)"
        )
    terms = [GEOMETRY_TERMS[g] for g in geometry]
    geometry_sets: list[tuple[cal.GeometryTerm, ...]] = [
        g for g in cal.GEOMETRY_FORMS if set(g) <= set(terms)
    ]
    bad = [t for t in tag_angle if t not in TAG_ANGLE_SIDES]
    if bad:
        raise CalibrationError(f"--tag-angle: {bad[0]!r} is none of symmetric, signed (or none)")
    tag_angle_forms = [f for t in dict.fromkeys(tag_angle) for f in TAG_ANGLE_SIDES[t]]
    unknown = sorted(set(refit) - {"tag", "channel"})
    if unknown:
        raise CalibrationError(f"--refit: {unknown[0]!r} is none of tag, channel")
    if not Path(truth).is_file():
        raise CalibrationError(f"truth file {truth}: no such file")
    items, drops, summaries = read_logs(logs, truth, site, fmt)
    build = survey_from_logs(site, items)
    drops.update(build.drops)
    survey = build.survey
    # reads without RSSI still calibrate the read/no-read model of a UHF tag filter
    read_only = survey.n_reads == 0 and any(any(a.read) for a in build.attempts.values())
    if survey.n_reads == 0 and not read_only:
        raise CalibrationError(
            "no read could be placed: "
            + (", ".join(f"{n} {r}" for r, n in drops.items()) or "the logs hold no reads")
        )
    if read_only and (offsets_only or phase_offsets or localise_heldout or residual_field):
        raise CalibrationError(
            "the logs' reads carry no RSSI: only the read/no-read model can be calibrated "
            "(no --offsets-only, --phase-offsets, --localise-heldout or --residual-field)"
        )
    positions = len(np.unique(survey.position)) if survey.n_reads else 0
    if not read_only and positions < 2:
        raise CalibrationError(
            f"the held-out error (k-fold over positions) needs reads at 2 positions or more "
            f"(files with truth); the logs place reads at {positions}"
        )
    if localise_heldout and positions < 3:
        raise CalibrationError(
            "--localise-heldout: each position left out is calibrated on the others, which "
            f"needs 3 positions or more; the logs place reads at {positions}"
        )
    progress(f"calibrate: {survey.n_reads} reads at {len(build.position_names)} positions")
    scenario = site.name
    rows: list[Row] = []
    read_fits: dict[str, cal.ReadModelFit] = {}
    phase_fit: cal.PhaseFit | None = None
    chosen: list[str] = []
    fields: dict[cal.AntennaKey, ResidualField] = {}
    with threadpool_limits(limits=1, user_api="blas"):  # small problems: threads only cost
        if read_only:
            fitted = previous_calibration(site)
            chosen.append("no read carries RSSI: RSSI model kept, read/no-read model fitted")
        elif offsets_only:
            previous = previous_calibration(site)
            missing = [r for r in survey.readers if r not in previous.models]
            if missing:
                raise CalibrationError(
                    f"--offsets-only: reader {missing[0]!r} has no rssi_model in {site_path}; "
                    "calibrate it fully first"
                )
            groups: list[cal.OffsetGroup] = [g for g in ("tag", "channel") if g in refit]
            ores = cal.calibrate_offsets(
                survey,
                previous,
                folds=folds,
                fold_order=fold_order,
                candidates=cal.offsets_candidates(groups),
            )
            fitted = ores.calibration
            rows += offsets_rows(scenario, ores)
            chosen.append(f"offsets-only: {ores.form.label} (lowest k-fold error)")
        else:
            previous_models = {r.id: r.rssi_model for r in site.readers if r.rssi_model}
            floors = _truncation_floors(survey) if truncated else None
            res = cal.calibrate(
                survey,
                folds=folds,
                previous=previous_models,
                truncation_floor_dbm=floors,
                fold_order=fold_order,
                multipath=multipath,
                reflector_stage=reflector_stage,
                selection=selection,
                geometry=geometry_sets,
                tag_angle=tag_angle_forms if np.unique(survey.tag).size > 1 else (),
            )
            fitted = res.calibration
            rows += calibration_rows(scenario, res, survey, fold_order)
            if residual_field:
                fields, gain = cal.residual_fields(fitted, survey, fixed_antennas(site))
                rows += field_rows(scenario, fields, gain)
            chosen.append(f"model form: {res.calibration.form.label} (lowest k-fold error)")
            if floors:
                rows += [
                    _row(scenario, r, "truncation_floor_dbm", "dBm", v) for r, v in floors.items()
                ]
        if phase_offsets:
            if survey.phase_rad is None:
                raise CalibrationError("--phase-offsets: the logs carry no phase")
            phase_fit = cal.fit_phase_offsets(survey, folds=folds, fold_order=fold_order)
            rows += phase_rows(scenario, phase_fit)
        read_fits = _read_models(site, build, read_model_fit)
        if localise_heldout:
            from rfidloc.heldout import localise_heldout as heldout_rows
            from rfidloc.heldout import position_truths, with_default_tags

            target, added = with_default_tags(site, survey.tags)
            if added:
                chosen.append(
                    f"--localise-heldout: {site_path} declares none of the logs' tags; "
                    f"localising {', '.join(added)} with a default fixed_tag entry"
                )
            if not target.tags:
                raise CalibrationError(
                    f"--localise-heldout: {site_path} declares no tag localised by fixed_tag"
                )
            rows += heldout_rows(
                target,
                survey,
                position_truths(target, items),
                folds=folds,
                fold_order=fold_order,
                multipath=multipath,
                reflector_stage=reflector_stage,
                geometry=geometry_sets,
                progress=progress,
            )
    for robot, fit in read_fits.items():
        rows += read_model_rows(scenario, robot, fit)
    for reason, n in sorted(drops.items()):
        rows.append(_row(scenario, reason, "dropped_reads", "reads", n))
    notes = (
        chosen
        + (
            [f"{n} reads dropped: {r}" for r, n in sorted(drops.items())]
            if read_only
            else _notes(survey, fitted, drops)
        )
        + [
            f"robot {robot}: read/no-read model "
            f"{'fitted' if f.identifiable else 'not identifiable'}: {f.reason}"
            for robot, f in read_fits.items()
        ]
        + [f"{s['log']}: {note}" for s in summaries for note in s["notes"]]  # type: ignore[attr-defined]
    )
    print(format_rows(rows, notes))
    if json_path:
        path = Path(json_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"site": site.name, "logs": summaries, "rows": rows, "notes": notes}
        path.write_text(json.dumps(doc, indent=2, default=str) + "\n", encoding="utf-8")
        progress(f"wrote {path}")
    if out:
        merged = merged_site(site, fitted, phase=phase_fit, read_models=read_fits, fields=fields)
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        Path(out).write_text(dump_site(merged), encoding="utf-8")
        progress(f"wrote {out}")
    return 0


GEOMETRY_TERMS: dict[str, cal.GeometryTerm] = {
    "tag-dipole": "tag_pattern",
    "antenna-yaw": "antenna_yaw",
}
"""``--geometry`` names of the geometry terms (``ModelForm.tag_pattern``, ``antenna_yaw``)."""
TAG_ANGLE_SIDES: dict[str, tuple[cal.TagAngleForm, ...]] = {
    "symmetric": cal.SYMMETRIC_TAG_ANGLE_FORMS,
    "signed": cal.SIGNED_TAG_ANGLE_FORMS,
}
"""``--tag-angle`` names of the per-tag angle-loss tables (``ModelForm.tag_angle_symmetric``)."""


def _read_models(
    site: Site, build: SurveyBuild, criterion: cal.ReadModelCriterion = "disagreements"
) -> dict[str, cal.ReadModelFit]:
    """Deyle's read/no-read fit for every robot with a UHF tag filter."""
    from rfidloc.estimation import resolve_site

    out: dict[str, cal.ReadModelFit] = {}
    specs = {(s.kind, s.entity_id): s for s in resolve_site(site)}
    for robot in site.robots:
        spec = specs.get(("uhf_tag_pf", robot.id))
        if spec is None:
            continue
        acc = build.attempts.get(robot.id, ReadAttempts())
        out[robot.id] = cal.fit_read_model(
            spec.config,
            np.array(acc.tag_xy, dtype=float).reshape(-1, 2),
            np.array(acc.antenna, dtype=np.int64),
            np.array(acc.tx_power_dbm, dtype=float),
            np.array(acc.read, dtype=bool),
            criterion=criterion,
            tag=np.array(acc.tag, dtype=np.int64),
        )
    return out


_HEADLINE = (
    "heldout_rssi_rmse",
    "heldout_rssi_rmse_chosen_form",
    "baseline_rssi_rmse",
    "previous_rssi_rmse",
    "fit_rssi_rmse",
    "heldout_rssi_rmse_without_antenna_offsets",
    "heldout_rssi_rmse_without_tag_offsets",
    "heldout_rssi_rmse_without_channel_offsets",
    "heldout_rssi_rmse_without_tag_angle_loss",
    "heldout_rssi_rmse_truncated_fit",
    "p_r_d0_dbm",
    "path_loss_exponent",
    "sigma_db",
    "antenna_gain_offset_db",
    "tag_offset_db",
    "phase_heldout_rms",
    "phase_uniform_rms",
    "read_model_identifiable",
    "tag_threshold_dbm",
    "reflection_loss_db",
    "read_noise_db",
    "dropped_reads",
    "median_pos_error",
    "mean_pos_error",
    "converged_share",
    "converged_in_2sigma",
    "centre_median_pos_error",
    "centre_mean_pos_error",
)


def format_rows(rows: Sequence[Row], notes: Sequence[str]) -> str:
    """The headline rows as a table, then the notes (every row is in ``--json``)."""
    lines = [f"{'entity':<34} {'metric':<44} {'value':>10}  unit"]
    for metric in _HEADLINE:
        for r in rows:
            if r["metric"] == metric:
                v = "-" if r["value"] is None else f"{r['value']:.4g}"
                entity = r["entity"] if r["kind"] == KIND else f"{r['entity'][:6]}.. {r['kind']}"
                lines.append(f"{entity:<34} {r['metric']:<44} {v:>10}  {r['unit']}")
    lines += [f"note: {n}" for n in notes]
    return "\n".join(lines)


__all__ = [
    "CalibrationError",
    "LogError",
    "merged_site",
    "previous_calibration",
    "read_logs",
    "run_calibrate",
    "survey_from_logs",
]
