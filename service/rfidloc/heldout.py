"""``rfidloc calibrate --localise-heldout``: leave-one-position-out localisation of fixed tags.

For each position (one file of one log: one truth epoch) the site's RSSI model is calibrated
(:func:`rfidloc.core.calibration.calibrate`, the form chosen by its own k-fold) on the reads
of every *other* position, merged into the site as ``--out`` would write it, and each site
tag (``tags:``, the ``fixed_tag`` estimator) read at the held-out position is localised from
all of that position's reads as one observation, with the config the merged site derives
under each of the plug-in's variants. The baseline is the centre of the tag's search bounds.
A site that declares none of the logs' tags gets a default entry for each
(:func:`with_default_tags`; a note says so).

Variants with ``random_effects`` get each antenna's random-effect std (eq. 2r of
:mod:`rfidloc.core.estimators.fixed_tag`) fitted inside the fold, from the k-fold held-out
residuals of the fold's own calibration (training positions only). Variants with
``residual_field`` get each fixed antenna's residual field
(:func:`rfidloc.core.calibration.residual_fields`) fitted inside the fold the same way: its
points and hyperparameters from the fold's calibration residuals at training positions only.

Rows ``{scenario, entity, kind, metric, unit, value}``: per position ``heldout_pos_error``
(entity ``EPC/file``), per tag and variant (kind ``fixed_tag`` or ``fixed_tag+VARIANT``)
``median_pos_error``, ``mean_pos_error``, ``converged_share`` and :mod:`rfidloc.scoring`'s
rows (``converged_in_2sigma``), ``median_pos_error_ci95_low``/``_high`` (the percentile
bootstrap of the median over positions, 2,000 resamples, seed 0), per antenna (entity
``EPC/READER:PORT``) the median over folds of the fitted ``sigma_sys_db``, the median over
folds of the residual field's hyperparameters (entity ``*``, kind ``fixed_tag+residual_field``:
``residual_field_length_scale_m``, ``_signal_share``, ``_loglik_gain``), and
``centre_median_pos_error``/``centre_mean_pos_error``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from rfidloc import wire
from rfidloc.core import calibration as cal
from rfidloc.core.estimators.fixed_tag import (
    FixedTagConfig,
    fit_random_effects,
    localise,
    observe,
)
from rfidloc.logs import LogItem
from rfidloc.scoring import StatusScore
from rfidloc.sites import Site

KIND = "fixed_tag"
Row = dict[str, Any]


def position_truths(
    site: Site, logs: Sequence[tuple[str, list[LogItem]]]
) -> list[tuple[str, str, dict[str, tuple[float, float]]]]:
    """Per survey position (the order :func:`rfidloc.calibrate.survey_from_logs` numbers
    them): the log's name, the file and the true world position of each tag there."""
    placed = {(r.id, a.port) for r in site.readers if r.band == "uhf" for a in r.antennas}
    out: dict[tuple[int, str], tuple[str, str, dict[str, tuple[float, float]]]] = {}
    for log_no, (name, items) in enumerate(logs):
        truth: dict[str, wire.Truth] = {}
        for item in items:
            msg = item.message
            if isinstance(msg, wire.Truth):
                truth[msg.entity_id] = msg
                continue
            for rnd in item.rounds():
                if (rnd.reader_id, rnd.antenna) not in placed:
                    continue
                key = (log_no, item.source)
                if key not in out:
                    out[key] = (name, item.source, {})
                tags = out[key][2]
                for read in rnd.reads:
                    tt = truth.get(read.epc)
                    if tt is not None and tt.kind == "tag":
                        tags.setdefault(read.epc, (tt.x, tt.y))
    return list(out.values())


def with_default_tags(site: Site, epcs: Sequence[str]) -> tuple[Site, list[str]]:
    """``site`` itself when it localises one of ``epcs`` with fixed_tag; else the site with a
    default ``tags:`` entry (every fixed UHF reader, the antennas' bounding box) for each of
    ``epcs`` it does not already place on an object, and those EPCs."""
    declared = {t.epc for t in site.tags if t.estimator.kind == KIND}
    if declared & set(epcs) or not any(r.robot is None and r.band == "uhf" for r in site.readers):
        return site, []
    on_objects = {t.epc for o in site.objects for t in o.tags}
    added = [e for e in epcs if e not in on_objects and site.tag(e) is None]
    if not added:
        return site, []
    doc = site.model_dump(mode="json")
    doc["tags"] = list(doc["tags"]) + [{"epc": e, "estimator": {"kind": KIND}} for e in added]
    return Site.model_validate(doc), added


def _row(scenario: str, entity: str, kind: str, metric: str, unit: str, value: float) -> Row:
    return {
        "scenario": scenario,
        "entity": entity,
        "kind": kind,
        "metric": metric,
        "unit": unit,
        "value": None if not math.isfinite(value) else round(float(value), 6),
    }


def _variant_params() -> dict[str, Any]:
    from rfidloc.estimation import plugin

    return dict(plugin(KIND).variants)


def _tag_configs(site: Site) -> dict[str, dict[str, FixedTagConfig]]:
    """EPC -> variant -> config of every fixed_tag of ``site`` (its own variant first)."""
    from rfidloc.estimation import plugin, resolve_site

    est = plugin(KIND)
    out: dict[str, dict[str, FixedTagConfig]] = {}
    for spec in resolve_site(site):
        if spec.kind != KIND:
            continue
        assert isinstance(spec.config, FixedTagConfig)
        configs = {spec.variant: spec.config}
        for name in est.variants:
            if name not in configs:
                configs[name] = est.with_variant(spec.config, name)
        out[spec.entity_id] = configs
    return out


def with_random_effects(
    config: FixedTagConfig, train: cal.Survey, prediction: np.ndarray
) -> FixedTagConfig:
    """``config`` with ``antenna_sigma_sys_db`` fitted on ``train``'s held-out residuals
    (``prediction``: the k-fold prediction of each read); an antenna without residuals keeps
    its reader's ``sigma_db``."""
    sigma, _ = fit_random_effects(
        train.antenna, train.position, train.rssi_dbm - prediction, len(train.antennas)
    )
    out = []
    for a in config.antennas:
        k = train.antennas.index((a.reader, a.port)) if (a.reader, a.port) in train.antennas else -1
        v = sigma[k] if k >= 0 else math.nan
        out.append(float(v) if math.isfinite(v) else config.model(a.reader).sigma_db)
    return config.model_copy(update={"antenna_sigma_sys_db": tuple(out)})


def bootstrap_median_ci(values: ArrayLike, n: int = 2000, seed: int = 0) -> tuple[float, float]:
    """The percentile bootstrap 95 % interval of the median of ``values``."""
    v = np.asarray(values, dtype=float)
    rng = np.random.default_rng(seed)
    meds = np.median(v[rng.integers(0, v.size, size=(n, v.size))], axis=1)
    return float(np.quantile(meds, 0.025)), float(np.quantile(meds, 0.975))


def localise_heldout(
    site: Site,
    survey: cal.Survey,
    positions: Sequence[tuple[str, str, dict[str, tuple[float, float]]]],
    *,
    folds: int = 5,
    fold_order: cal.FoldOrder = "blocks",
    multipath: Sequence[tuple[cal.ReflectorKind, ...]] | None = None,
    reflector_stage: cal.ReflectorStage = "last",
    geometry: Sequence[tuple[cal.GeometryTerm, ...]] | None = None,
    progress: Any = lambda _m: None,
) -> list[Row]:
    """The leave-one-position-out rows (module docstring)."""
    from rfidloc.calibrate import fixed_antennas, merged_site

    tags = {t.epc for t in site.tags if t.estimator.kind == KIND}
    errors: dict[tuple[str, str, str], list[float]] = {}
    centre: dict[tuple[str, str], list[float]] = {}
    scores: dict[tuple[str, str, str], StatusScore] = {}
    sigmas: dict[tuple[str, str, str], list[float]] = {}
    hyper: dict[tuple[str, str], list[float]] = {}
    wants_field = any(v.get("residual_field") for v in _variant_params().values())
    rows: list[Row] = []
    ids = np.unique(survey.position)
    for p in ids:
        scenario, source, truth = positions[int(p)]
        here = survey.position == p
        wanted = [e for e in truth if e in tags and e in survey.tags]
        if not wanted or np.all(here):
            continue
        train = survey.subset(~here)
        fit = cal.calibrate(
            train,
            folds=folds,
            fold_order=fold_order,
            multipath=multipath,
            reflector_stage=reflector_stage,
            geometry=geometry,
            measure=False,  # only the fit and its k-fold predictions are used here
        )
        fields: dict[cal.AntennaKey, Any] = {}
        if wants_field and train.tag_xy is not None:
            fields, gain = cal.residual_fields(fit.calibration, train, fixed_antennas(site))
            if fields:
                f = next(iter(fields.values()))
                for m, v in (
                    ("length_scale_m", f.length_scale_m),
                    ("signal_share", f.signal_share),
                    ("loglik_gain", gain),
                ):
                    hyper.setdefault((scenario, m), []).append(v)  # fmt: skip
        configs = _tag_configs(merged_site(site, fit.calibration, fields=fields))
        for by_variant in configs.values():
            for variant, config in by_variant.items():
                if config.random_effects and config.antenna_sigma_sys_db is None:
                    by_variant[variant] = with_random_effects(config, train, fit.heldout.prediction)
        progress(f"localise-heldout: {source} ({int(p) + 1}/{ids.size})")
        for epc in wanted:
            sel = here & (survey.tag == survey.tags.index(epc))
            tx, ty = truth[epc]
            for variant, config in configs[epc].items():
                if config.antenna_sigma_sys_db is not None:
                    for a, v in zip(config.antennas, config.antenna_sigma_sys_db, strict=True):
                        key = (scenario, f"{epc}/{a.reader}:{a.port}", variant)
                        sigmas.setdefault(key, []).append(v)
                index = [config.index(*survey.antennas[a]) for a in range(len(survey.antennas))]
                keep = np.array([index[a] is not None for a in survey.antenna[sel]], bool)
                ant = np.array([index[a] for a in survey.antenna[sel][keep]], dtype=np.int64)
                obs = observe(
                    config, ant, survey.rssi_dbm[sel][keep], survey.channel_mhz[sel][keep]
                )
                est = localise(config, obs)
                err = (est.x - tx, est.y - ty)
                label = KIND if variant == "faithful" else f"{KIND}+{variant}"
                errors.setdefault((scenario, epc, label), []).append(math.hypot(*err))
                scores.setdefault((scenario, epc, label), StatusScore()).add(
                    est.status.value, err, est.cov
                )
                file = source.rsplit("/", 1)[-1]
                rows.append(
                    _row(
                        scenario, f"{epc}/{file}", label, "heldout_pos_error", "m", math.hypot(*err)
                    )
                )
            x0, y0, x1, y1 = next(iter(configs[epc].values())).bounds
            cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
            centre.setdefault((scenario, epc), []).append(math.hypot(cx - tx, cy - ty))
    for (scenario, epc, label), errs in errors.items():
        e = np.array(errs)
        s = scores[(scenario, epc, label)]
        rows += [
            _row(scenario, epc, label, "n_positions", "positions", float(e.size)),
            _row(scenario, epc, label, "median_pos_error", "m", float(np.median(e))),
            *(_row(scenario, epc, label, f"median_pos_error_ci95_{side}", "m", v)
              for side, v in zip(("low", "high"), bootstrap_median_ci(e), strict=True)),
            _row(scenario, epc, label, "mean_pos_error", "m", float(np.mean(e))),
            _row(scenario, epc, label, "converged_share", "1", s.converged_share),
            *(_row(scenario, epc, label, m, "1" if m.startswith("converged_") else "m", v)
              for m, v in s.rows()),
        ]  # fmt: skip
    for (scenario, entity, variant), vals in sigmas.items():
        label = KIND if variant == "faithful" else f"{KIND}+{variant}"
        rows.append(_row(scenario, entity, label, "sigma_sys_db", "dB", float(np.median(vals))))
    for (scenario, m), vals in hyper.items():
        unit = "m" if m == "length_scale_m" else "1"
        rows.append(
            _row(scenario, "*", f"{KIND}+residual_field", f"residual_field_{m}", unit,
                 float(np.median(vals)))
        )  # fmt: skip
    for (scenario, epc), errs in centre.items():
        e = np.array(errs)
        rows += [
            _row(scenario, epc, "centre", "centre_median_pos_error", "m", float(np.median(e))),
            _row(scenario, epc, "centre", "centre_mean_pos_error", "m", float(np.mean(e))),
        ]
    return rows
