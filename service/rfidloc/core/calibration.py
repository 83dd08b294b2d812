"""Calibrating a site's RF model from reads at known positions.

**RSSI model** (:class:`rfidloc.core.pathloss.RssiModel`, Saab & Msheik eq. 3 with offsets).
A read of tag ``t`` by antenna ``a`` of reader ``r`` on channel ``f`` at distance ``d`` and
off-boresight angle ``phi`` is modelled as

    P = P_r(d0) - 10 q log10(d / d0) - L_D(phi) - L_t(phi) + g_a + tau_t + c_{r,f} + X_sigma.

For a fixed form of ``L_D`` every term is linear in its parameters: ``L_D`` is ``c phi^2``
(quadratic, Example 1), ``0`` then ``c phi^2`` beyond a flat half width (piecewise, Section
VI; the width is part of the form) or a table of losses at knots, linearly interpolated
(tabulated, symmetric in ``|phi|`` or not; the knot step is part of the form), each anchored
at ``L_D(0) = 0``. So a form is fitted by weighted linear least squares (the normal
equations; :func:`scipy.optimize.lsq_linear` when a bound, ``q > 0`` or ``c >= 0``, is
active) on the reads aggregated per (position, antenna, tag, channel, geometry): the same
minimiser as over single reads, since a cell's reads share their model mean.

**Per-tag angle loss** (``ModelForm.tag_angle_step_deg``): each tag's own deviation
``L_t(phi)`` from the common ``L_D``, a table in ``|phi|`` or in signed ``phi`` at knots
every 10 or 20 deg, zero mean
over the tags at each knot (the common part stays in ``L_D``) and shrunk towards none by its
own ridge; still linear. :func:`calibrate` tries it on the best linear form and keeps it only
when its k-fold error is lower.

**Multipath forms** add plane reflectors (``ModelForm.reflectors``: a floor, a wall) whose
image paths add coherently to the direct one (``RssiModel.multipath_db``); the model is then
nonlinear in the planes' geometry and coefficients, fitted by variable projection
(:func:`_fit_reflectors`). :func:`calibrate` tries them on the best linear form and keeps
them only when their k-fold error is lower (after the per-tag stage), or with
``reflector_stage="first"`` puts the first plane in every candidate and tries the others,
and none, last.

**Identifiability.** ``P_r(d0)`` is a level that every offset could absorb, so each offset
group has zero mean over its levels seen in the fit (sum-to-zero coding): antennas within
their reader, channels within their reader, tags over all tags. ``P_r(d0)`` is then the
reader's average antenna, channel and tag; a channel or tag the fit never saw gets 0, that
average. ``q`` is fitted only when the reader's distances vary (else it keeps the previous
or default value), ``L_D`` only when its angles do.

**Regularisation.** The offsets can be shrunk towards 0 by a ridge penalty worth ``ridge``
positions of reads per level (0: none).

**Held-out error** is k-fold over positions: a position (a file, a truth epoch) is never
split between folds. By default folds are contiguous blocks of positions in log order, a
spatial block design (Roberts et al. 2017, Ecography 40:913): neighbouring positions see
the same multipath, so folds that interleave them measure interpolation between surveyed
points rather than the error at a new place; ``interleaved`` deals positions one by one.
The form and ridge are chosen by their k-fold error; :func:`calibrate` also reports a
nested estimate (the choice made inside each outer training set), which does not reuse the
test reads for the choice; with ``selection="stack"`` the nested prediction is every scored
candidate's combined by stacking weights (Breiman 1996, :func:`stack_weights`) fitted on the
inner folds' out-of-fold predictions. The baseline predicts each reader's mean RSSI.

**Censoring.** A log that keeps only successful reads is truncated: where links are weak the
logged RSSI is biased upwards (missed reads would have been low), which flattens the fitted
path loss (``q`` too small). :func:`fit_rssi` can refine the fit by maximum likelihood of a
Gaussian truncated at a floor (the lowest RSSI the log can hold); that corrects truncation
at the floor only, not a log that drops whole rounds for reasons it does not record.

**Phase** (:func:`fit_phase_offsets`): ``phase = 4 pi d f / c + o_{a,f} (mod 2 pi)``;
``o_{a,f}`` is the circular mean of ``phase - 4 pi d f / c`` per antenna and channel.

**Read/no-read** (:func:`fit_read_model`): Deyle et al.'s forward link (eqs. 3-5) predicts
a read iff ``P_rdr + CL + G_tag + gain(d, theta; reflection) >= P_th``; the threshold and
the cable loss enter only through ``P_th - CL - G_tag``, so the fit gives that sum (reported
as ``P_th`` with the cable loss kept) and the reflection loss per bounce, by minimising
disagreements as eq. 2 counts them.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares, lsq_linear, minimize
from scipy.special import log_ndtr

from rfidloc.core import rf
from rfidloc.core.angles import wrap_angle
from rfidloc.core.pathloss import (
    AngleLoss,
    PathLossModel,
    PiecewiseLoss,
    QuadraticLoss,
    Reflector,
    RssiModel,
    TabulatedLoss,
    TagPattern,
)
from rfidloc.core.residual_field import ResidualField, cell_means, fit_fields

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
AntennaKey = tuple[str, int]
"""(reader id, antenna port)."""

OffsetGroup = Literal["antenna", "tag", "channel"]
ReflectorKind = Literal["floor", "wall"]
"""A reflector the fit places: ``floor``, a horizontal plane below antenna and tags (its
distance free); ``wall``, a vertical plane (its distance and normal azimuth free)."""
ReflectorStage = Literal["last", "first"]
"""Where :func:`calibrate` brings in the reflectors: tried on the best form without them
(``last``), or the first set in every form, the others (and none) tried in its place."""
Selection = Literal["best", "stack"]
"""How :func:`calibrate` predicts from its candidates: the one with the lowest k-fold error
(``best``), or a weighted combination of every candidate scored (``stack``, Breiman 1996)."""
FoldOrder = Literal["blocks", "interleaved"]
"""How positions (in log order) are dealt into folds: contiguous blocks, or one by one."""
OFFSET_GROUPS: tuple[OffsetGroup, ...] = ("antenna", "tag", "channel")

_MIN_LOG_DISTANCE_SPREAD = 0.01
"""q is fitted only when the reader's log10 distances spread by more than this (2 %)."""
_MIN_ANGLE_SPREAD_DEG = 5.0
"""L_D is fitted only when the reader's angles reach this far off boresight."""
_Q_BOUNDS = (0.05, 10.0)
_STABILISER = 1e-9
"""Relative ridge on every coefficient but the level, so unsupported knots stay finite."""


# ------------------------------------------------------------------ data


@dataclass(frozen=True)
class Survey:
    """Reads at known geometry, one entry per read (arrays of equal length).

    ``antenna`` and ``tag`` index ``antennas`` and ``tags``; ``position`` labels the unit
    of the k-fold (reads of one file or truth epoch share it); ``channel_mhz`` and
    ``phase_rad`` are NaN where not reported; ``tag_bearing_rad`` is the world direction from
    the tag to the antenna (the argument of :class:`pathloss.TagPattern`), None when the
    survey does not give it; ``tag_xy`` the tag's world position (n, 2), or None.
    """

    distance_m: FloatArray
    angle_rad: FloatArray
    antenna: IntArray
    tag: IntArray
    channel_mhz: FloatArray
    rssi_dbm: FloatArray
    position: IntArray
    antennas: tuple[AntennaKey, ...]
    tags: tuple[str, ...]
    phase_rad: FloatArray | None = None
    tag_bearing_rad: FloatArray | None = None
    tag_xy: FloatArray | None = None

    def __post_init__(self) -> None:
        n = self.rssi_dbm.shape[0]
        arrays = {
            "distance_m": self.distance_m,
            "angle_rad": self.angle_rad,
            "antenna": self.antenna,
            "tag": self.tag,
            "channel_mhz": self.channel_mhz,
            "position": self.position,
        }
        if self.phase_rad is not None:
            arrays["phase_rad"] = self.phase_rad
        if self.tag_bearing_rad is not None:
            arrays["tag_bearing_rad"] = self.tag_bearing_rad
        for name, arr in arrays.items():
            if arr.shape != (n,):
                raise ValueError(f"{name}: {arr.shape[0]} entries, rssi_dbm has {n}")
        if self.tag_xy is not None and self.tag_xy.shape != (n, 2):
            raise ValueError(f"tag_xy: shape {self.tag_xy.shape}, need ({n}, 2)")
        for name in ("distance_m", "angle_rad", "rssi_dbm"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"{name}: every value must be finite")
        if n and np.min(self.distance_m) <= 0:
            raise ValueError("distance_m: distances must be positive")
        if n and (self.antenna.min() < 0 or self.antenna.max() >= len(self.antennas)):
            raise ValueError(f"antenna: indices must be in [0, {len(self.antennas)})")
        if n and (self.tag.min() < 0 or self.tag.max() >= len(self.tags)):
            raise ValueError(f"tag: indices must be in [0, {len(self.tags)})")

    @property
    def n_reads(self) -> int:
        """Number of reads."""
        return int(self.rssi_dbm.shape[0])

    @property
    def readers(self) -> tuple[str, ...]:
        """Reader ids in the order their antennas are listed."""
        return tuple(dict.fromkeys(r for r, _ in self.antennas))

    def reader_index(self) -> IntArray:
        """Per read, the index of its reader in :attr:`readers`."""
        readers = self.readers
        of_antenna = np.array([readers.index(r) for r, _ in self.antennas], dtype=np.int64)
        return of_antenna[self.antenna]

    def subset(self, mask: NDArray[np.bool_]) -> Survey:
        """The reads where ``mask`` is true (same level tables)."""
        return replace(
            self,
            distance_m=self.distance_m[mask],
            angle_rad=self.angle_rad[mask],
            antenna=self.antenna[mask],
            tag=self.tag[mask],
            channel_mhz=self.channel_mhz[mask],
            rssi_dbm=self.rssi_dbm[mask],
            position=self.position[mask],
            phase_rad=None if self.phase_rad is None else self.phase_rad[mask],
            tag_bearing_rad=None if self.tag_bearing_rad is None else self.tag_bearing_rad[mask],
            tag_xy=None if self.tag_xy is None else self.tag_xy[mask],
        )


def position_folds(position: IntArray, k: int, order: FoldOrder = "blocks") -> IntArray:
    """Fold of each read: positions in order of first appearance, cut into ``k`` contiguous
    blocks or dealt one by one (``interleaved``); whole positions only. ``k`` is capped at
    the number of positions."""
    _, first = np.unique(position, return_index=True)
    return _deal([int(p) for p in position[np.sort(first)]], k, order)[position]


def _deal(positions: Sequence[int], k: int, order: FoldOrder) -> IntArray:
    """A lookup array position -> fold for ``positions`` in log order."""
    n = len(positions)
    if n < 2:
        raise ValueError(f"k-fold needs at least 2 positions, the reads have {n}")
    k = min(k, n)
    table = -np.ones(max(positions) + 1, dtype=np.int64)
    for i, p in enumerate(positions):
        table[p] = i * k // n if order == "blocks" else i % k
    return table


@dataclass(frozen=True)
class _Cells:
    """Reads aggregated per (position, antenna, tag, channel, geometry)."""

    index: IntArray  # cell of each read
    count: FloatArray
    mean: FloatArray
    within_ss: FloatArray  # per cell, the reads' squared deviations from its mean
    distance_m: FloatArray
    angle_rad: FloatArray
    antenna: IntArray
    tag: IntArray
    reader: IntArray
    channel_mhz: FloatArray
    position: IntArray
    bearing_rad: FloatArray | None

    @classmethod
    def of(cls, s: Survey) -> _Cells:
        reader = s.reader_index()
        chan = np.nan_to_num(s.channel_mhz, nan=-1.0)
        bearing = np.zeros(s.n_reads) if s.tag_bearing_rad is None else s.tag_bearing_rad
        keys = np.column_stack(
            [s.position, s.antenna, s.tag, chan, s.distance_m, s.angle_rad, bearing]
        ).astype(float)
        uniq, first, inverse, count = np.unique(
            keys, axis=0, return_index=True, return_inverse=True, return_counts=True
        )
        inverse = inverse.ravel()
        total = np.bincount(inverse, s.rssi_dbm, minlength=len(uniq))
        mean = total / count
        within = np.asarray(
            np.bincount(inverse, (s.rssi_dbm - mean[inverse]) ** 2, minlength=len(uniq)),
            dtype=float,
        )
        return cls(
            index=inverse.astype(np.int64),
            count=count.astype(float),
            mean=mean,
            within_ss=within,
            distance_m=s.distance_m[first],
            angle_rad=s.angle_rad[first],
            antenna=s.antenna[first],
            tag=s.tag[first],
            reader=reader[first],
            channel_mhz=s.channel_mhz[first],
            position=s.position[first],
            bearing_rad=None if s.tag_bearing_rad is None else s.tag_bearing_rad[first],
        )

    def as_survey(self, survey: Survey, which: NDArray[np.bool_] | None = None) -> Survey:
        """The cells (those in ``which``) as a survey of one read each, at their means."""
        w = np.ones(self.count.shape, bool) if which is None else which
        return Survey(
            distance_m=self.distance_m[w],
            angle_rad=self.angle_rad[w],
            antenna=self.antenna[w],
            tag=self.tag[w],
            channel_mhz=self.channel_mhz[w],
            rssi_dbm=self.mean[w],
            position=self.position[w],
            antennas=survey.antennas,
            tags=survey.tags,
            tag_bearing_rad=None if self.bearing_rad is None else self.bearing_rad[w],
        )


# ------------------------------------------------------------------ model forms


@dataclass(frozen=True)
class ModelForm:
    """One candidate: the L_D form, its shape parameter, the offsets used and the ridge."""

    angle: Literal["quadratic", "piecewise", "tabulated"] = "quadratic"
    flat_half_width_deg: float = 30.0
    step_deg: float = 10.0
    symmetric: bool = True
    groups: frozenset[OffsetGroup] = frozenset(OFFSET_GROUPS)
    ridge: float = 0.0
    reflectors: tuple[ReflectorKind, ...] = ()
    """Plane reflectors fitted per reader (multipath, :class:`pathloss.Reflector`)."""
    tag_angle_step_deg: float = 0.0
    """Per-tag angle loss: each tag's deviation from ``L_D``, tabulated every this many
    degrees (in ``|phi|`` or signed, :attr:`tag_angle_symmetric`; zero mean over the tags at
    every knot); 0: none."""
    tag_angle_ridge: float = 1.0
    """Ridge on the per-tag angle deviations (positions' worth of reads per tag and knot)."""
    tag_angle_symmetric: bool = True
    """The per-tag table in ``|phi|`` (True) or in signed ``phi``: a tag on a strip is shadowed
    by and coupled to neighbours that do not lie alike on its two sides (an edge tag has them
    on one side only), so its deviation need not be even in ``phi``."""
    tag_pattern: bool = False
    """The tags' own dipole pattern (:class:`pathloss.TagPattern`): one axis (yaw) shared by
    the survey's tags, found by a grid search, and its scale fitted (linear given the axis);
    needs the survey's ``tag_bearing_rad``."""
    antenna_yaw: bool = False
    """Each antenna's boresight offset from its stated aim, found by a grid search
    (coordinate-wise over the antennas)."""

    @property
    def label(self) -> str:
        """A short name, e.g. ``tabulated-10deg,ridge=1`` or ``quadratic+floor,ridge=1``."""
        if self.angle == "piecewise":
            shape = f"piecewise-{self.flat_half_width_deg:g}deg"
        elif self.angle == "tabulated":
            side = "" if self.symmetric else "-asymmetric"
            shape = f"tabulated-{self.step_deg:g}deg{side}"
        else:
            shape = "quadratic"
        if self.tag_angle_step_deg > 0:
            side = "" if self.tag_angle_symmetric else "-signed"
            ridge = f"(ridge={self.tag_angle_ridge:g})"
            shape += f"+tag-angle-{self.tag_angle_step_deg:g}deg{side}{ridge}"
        shape += "+tag-dipole" * self.tag_pattern + "+antenna-yaw" * self.antenna_yaw
        shape += "".join(f"+{r}" for r in self.reflectors)
        return f"{shape},ridge={self.ridge:g}"

    def without(self, group: OffsetGroup) -> ModelForm:
        """The same form without one offset group (without tags: no per-tag angle loss)."""
        step = 0.0 if group == "tag" else self.tag_angle_step_deg
        return replace(self, groups=self.groups - {group}, tag_angle_step_deg=step)

    def loss_basis(self, phi_rad: FloatArray) -> tuple[FloatArray, Sequence[float]]:
        """Columns of ``L_D`` per unit coefficient (from the loss classes themselves) and,
        for the tabulated form, the knots (the zero knot carries no column)."""
        if self.angle == "quadratic":
            return QuadraticLoss(coeff_db_per_deg2=1.0).loss_db(phi_rad)[:, None], ()
        if self.angle == "piecewise":
            loss = PiecewiseLoss(flat_half_width_deg=self.flat_half_width_deg, coeff_db_per_deg2=1)
            return loss.loss_db(phi_rad)[:, None], ()
        knots = self.knots(phi_rad)
        cols = []
        for j, k in enumerate(knots):
            if k == 0.0:
                continue
            unit = tuple(1.0 if i == j else 0.0 for i in range(len(knots)))
            table = TabulatedLoss(angles_deg=knots, loss_db_values=unit, symmetric=self.symmetric)
            cols.append(table.loss_db(phi_rad))
        return np.column_stack(cols), knots

    def knots(self, phi_rad: FloatArray) -> tuple[float, ...]:
        """Tabulated knots: 0, multiples of the step, and the widest angle seen on each side
        (rounded up to 0.1 deg); no knot lies beyond the data, and past the table the loss
        at its end holds (``TabulatedLoss``), so the fit never extrapolates a slope."""
        deg = np.degrees(phi_rad)
        if self.symmetric:
            return (0.0, *self._side(float(np.max(np.abs(deg)))))
        left = self._side(float(max(0.0, -np.min(deg))))
        return (*(-k for k in reversed(left)), 0.0, *self._side(float(max(0.0, np.max(deg)))))

    def _side(self, extent_deg: float) -> list[float]:
        """Positive knots up to ``extent_deg``: the step's multiples, then the extent (a last
        interval shorter than half a step is merged into the one before)."""
        edge = math.ceil(extent_deg * 10.0 - 1e-9) / 10.0
        if edge <= 0.0:
            return []
        s = self.step_deg
        inner = [i * s for i in range(1, math.ceil(edge / s)) if i * s < edge - 0.5 * s]
        return [*inner, edge]

    def angle_loss(self, coefs: FloatArray, knots: Sequence[float]) -> AngleLoss:
        """The fitted ``L_D`` as one of :mod:`rfidloc.core.pathloss`'s loss models."""
        if self.angle == "quadratic":
            return QuadraticLoss(coeff_db_per_deg2=max(0.0, float(coefs[0])))
        if self.angle == "piecewise":
            return PiecewiseLoss(
                flat_half_width_deg=self.flat_half_width_deg,
                coeff_db_per_deg2=max(0.0, float(coefs[0])),
            )
        values = iter(coefs.tolist())
        table = tuple(0.0 if k == 0.0 else float(next(values)) for k in knots)
        return TabulatedLoss(
            angles_deg=tuple(knots), loss_db_values=table, symmetric=self.symmetric
        )


def default_candidates(ridges: Sequence[float] = (0.0, 1.0, 10.0)) -> list[ModelForm]:
    """The forms compared by default: quadratic; piecewise with a flat 15, 30 or 45 deg;
    tabulated symmetric every 10 or 20 deg and asymmetric every 20 deg; each with every
    ridge (in positions' worth of reads per offset level). :func:`calibrate` then tries the
    best of them with each reflector set of :data:`MULTIPATH_FORMS`."""
    shapes = [
        ModelForm("quadratic"),
        *(ModelForm("piecewise", flat_half_width_deg=w) for w in (15.0, 30.0, 45.0)),
        *(ModelForm("tabulated", step_deg=s) for s in (10.0, 20.0)),
        ModelForm("tabulated", step_deg=20.0, symmetric=False),
    ]
    return [replace(f, ridge=r) for f in shapes for r in ridges]


TagAngleForm = tuple[float, float] | tuple[float, float, bool]
"""A per-tag angle loss: (knot step in deg, ridge in positions' worth of reads per tag and
knot[, symmetric: in ``|phi|``, the default, or in signed ``phi``])."""
SYMMETRIC_TAG_ANGLE_FORMS: tuple[TagAngleForm, ...] = ((20.0, 0.1), (20.0, 1.0), (10.0, 1.0))
"""The per-tag tables in ``|phi|``."""
SIGNED_TAG_ANGLE_FORMS: tuple[TagAngleForm, ...] = tuple(
    (step, ridge, False) for step, ridge, *_ in SYMMETRIC_TAG_ANGLE_FORMS
)
"""The same tables in signed ``phi`` (:attr:`ModelForm.tag_angle_symmetric`)."""
TAG_ANGLE_FORMS: tuple[TagAngleForm, ...] = SYMMETRIC_TAG_ANGLE_FORMS + SIGNED_TAG_ANGLE_FORMS
"""The per-tag angle losses tried by default on the best linear form."""

GeometryTerm = Literal["tag_pattern", "antenna_yaw"]
GEOMETRY_FORMS: tuple[tuple[GeometryTerm, ...], ...] = (
    ("tag_pattern",),
    ("antenna_yaw",),
    ("tag_pattern", "antenna_yaw"),
)
"""The sets of geometry terms: the tags' dipole pattern (:attr:`ModelForm.tag_pattern`),
the antennas' aim (:attr:`ModelForm.antenna_yaw`), and both."""
DEFAULT_GEOMETRY_FORMS: tuple[tuple[GeometryTerm, ...], ...] = (("tag_pattern",),)
"""Those tried by default on the best form after the per-tag stage: the tags' pattern. The
antennas' aim is a named option: an aim offset trades against a free angle-loss table (the
table's shape follows the shifted angles), so a fit of both finds offsets that describe the
training positions, not the antennas."""

MULTIPATH_FORMS: tuple[tuple[ReflectorKind, ...], ...] = (("floor",), ("wall",))
"""The reflector sets tried by default on top of the best linear form: one plane below
antenna and tags, or one wall, per reader."""


# ------------------------------------------------------------------ the fitted model


@dataclass(frozen=True)
class RssiCalibration:
    """A fitted RSSI model: one :class:`RssiModel` per reader and the offsets."""

    models: dict[str, RssiModel]
    antenna_offsets_db: dict[AntennaKey, float]
    tag_offsets_db: dict[str, float]
    form: ModelForm
    fitted: dict[str, tuple[str, ...]] = field(default_factory=dict)
    """Per reader, the terms actually fitted (``q``, ``angle_loss``, offset groups)."""
    tag_angle_loss: dict[str, TabulatedLoss] = field(default_factory=dict)
    """Per tag, its angle loss beyond the reader's ``L_D`` (tags not listed: none)."""
    boresight_offsets_deg: dict[AntennaKey, float] = field(default_factory=dict)
    """Per antenna, its aim less the stated one (``AntennaSpec.boresight_offset_deg``)."""
    tag_patterns: dict[str, TagPattern] = field(default_factory=dict)
    """Per tag, its own gain pattern (``Site.tag_patterns``; tags not listed: none)."""

    def aimed_angle_rad(self, s: Survey) -> FloatArray:
        """Per read, its angle off the antenna's calibrated boresight."""
        if not self.boresight_offsets_deg:
            return s.angle_rad
        off = np.radians([self.boresight_offsets_deg.get(a, 0.0) for a in s.antennas])
        return np.asarray(wrap_angle(s.angle_rad - off[s.antenna]), dtype=float)

    def tag_terms_db(self, s: Survey, phi_rad: FloatArray | None = None) -> FloatArray:
        """Per read, ``tau_t - L_t(phi) - L_tag``: the tag's offset less its own angle loss
        and its gain pattern (``phi_rad``: the angles off the calibrated boresights)."""
        phi = self.aimed_angle_rad(s) if phi_rad is None else phi_rad
        tag = np.array([self.tag_offsets_db.get(t, 0.0) for t in s.tags])
        out = tag[s.tag] if len(tag) else np.zeros(s.n_reads)
        for j, epc in enumerate(s.tags):
            loss = self.tag_angle_loss.get(epc)
            pattern = self.tag_patterns.get(epc)
            m = s.tag == j
            if loss is not None and m.any():
                out[m] -= loss.loss_db(phi[m])
            if pattern is not None and m.any() and s.tag_bearing_rad is not None:
                out[m] -= pattern.loss_db(s.tag_bearing_rad[m])
        return np.asarray(out, dtype=float)

    def predict(self, s: Survey) -> FloatArray:
        """Mean RSSI of each read (``RssiModel.mean_rss_dbm``; unseen levels get 0 dB)."""
        out = np.empty(s.n_reads)
        reader = s.reader_index()
        ant = np.array([self.antenna_offsets_db.get(a, 0.0) for a in s.antennas])
        phi = self.aimed_angle_rad(s)
        tag = self.tag_terms_db(s, phi)
        for i, rid in enumerate(s.readers):
            m = reader == i
            model = self.models.get(rid)
            if model is None:  # a reader the fit never saw
                out[m] = np.nan
                continue
            out[m] = model.mean_rss_dbm(
                s.distance_m[m],
                phi[m],
                antenna_offset_db=ant[s.antenna[m]] if len(ant) else 0.0,
                tag_offset_db=tag[m],
                channel_mhz=s.channel_mhz[m],
            )
        return out

    def with_sigma(self, sigma_db: Mapping[str, float]) -> RssiCalibration:
        """The same calibration with each reader's ``sigma_db`` replaced."""
        models = {
            r: m.model_copy(update={"sigma_db": float(sigma_db.get(r, m.sigma_db))})
            for r, m in self.models.items()
        }
        return replace(self, models=models)


def _effects(levels: IntArray, n_levels: int) -> tuple[FloatArray, FloatArray]:
    """Sum-to-zero coding: per read its row of E (K x (K-1)), and E itself."""
    e = np.zeros((n_levels, max(n_levels - 1, 0)))
    if n_levels > 1:
        e[: n_levels - 1] = np.eye(n_levels - 1)
        e[n_levels - 1] = -1.0
    return e[levels], e


@dataclass
class _Design:
    columns: list[FloatArray] = field(default_factory=list)
    lower: list[float] = field(default_factory=list)
    upper: list[float] = field(default_factory=list)
    penalties: list[tuple[slice, FloatArray, float]] = field(default_factory=list)
    # slots of the parameters, filled per reader / group
    slots: dict[str, slice] = field(default_factory=dict)

    def add(self, name: str, cols: FloatArray, lo: float = -np.inf, hi: float = np.inf) -> None:
        cols = cols.reshape(cols.shape[0], -1)
        start = sum(c.shape[1] for c in self.columns)
        self.columns.append(cols)
        self.lower += [lo] * cols.shape[1]
        self.upper += [hi] * cols.shape[1]
        self.slots[name] = slice(start, start + cols.shape[1])

    @property
    def n_params(self) -> int:
        return sum(c.shape[1] for c in self.columns)


def _levels(values: IntArray) -> tuple[NDArray[np.int64], IntArray]:
    uniq, inv = np.unique(values, return_inverse=True)
    return uniq.astype(np.int64), inv.ravel().astype(np.int64)


def _channel_levels(mhz: FloatArray) -> tuple[FloatArray, IntArray]:
    """Distinct channels (rounded to 1 kHz) and the index of each entry (-1: unknown)."""
    known = np.isfinite(mhz)
    rounded = np.round(np.where(known, mhz, 0.0), 3)
    uniq = np.unique(rounded[known])
    idx = np.where(known, np.searchsorted(uniq, rounded), -1)
    return uniq.astype(float), idx.astype(np.int64)


def _unit_log_distance(d_m: FloatArray, d0_m: float) -> FloatArray:
    """``-10 log10(d / d0)``, the term ``q`` multiplies, from eq. 4 itself (q = 1)."""
    unit = PathLossModel(
        p_r_d0_dbm=0.0, d0_m=d0_m, q=1.0, angle_loss=QuadraticLoss(coeff_db_per_deg2=0)
    )
    return unit.mean_rss_dbm(d_m, np.zeros_like(d_m))


def fit_rssi(
    survey: Survey,
    form: ModelForm,
    *,
    previous: Mapping[str, RssiModel] | None = None,
    d0_m: float = 1.0,
    truncation_floor_dbm: Mapping[str, float] | None = None,
) -> RssiCalibration:
    """Fit the RSSI model of every reader in ``survey`` with one form (module docstring).

    ``previous`` gives, per reader, the ``q`` and ``L_D`` kept when the reads cannot
    identify them (one distance, or no angle off boresight) and the ``sigma_db`` kept;
    without it the defaults of :class:`RssiModel`. With ``truncation_floor_dbm`` (per
    reader) the least-squares fit is refined by the truncated-Gaussian likelihood.
    """
    cells = _Cells.of(survey)
    return _fit_cells(
        survey, cells, np.ones(len(cells.count), bool), form, previous, d0_m, truncation_floor_dbm
    )


def _fit_cells(
    survey: Survey,
    cells: _Cells,
    use: NDArray[np.bool_],
    form: ModelForm,
    previous: Mapping[str, RssiModel] | None,
    d0_m: float,
    truncation_floor_dbm: Mapping[str, float] | None = None,
    geometry: tuple[FloatArray, float | None] | None = None,
) -> RssiCalibration:
    """Fit one form on the cells in ``use``. ``geometry``: the antennas' boresight offsets
    (rad, per antenna index) and the tags' axis (deg) of a form with geometry terms; None:
    searched (:func:`_fit_geometry`)."""
    if geometry is None and (form.tag_pattern or form.antenna_yaw):
        return _fit_geometry(survey, cells, use, form, previous, d0_m, truncation_floor_dbm)
    previous = previous or {}
    readers = survey.readers
    w = cells.count[use]
    y = cells.mean[use].copy()
    d = cells.distance_m[use]
    phi = cells.angle_rad[use]
    aim, tag_yaw = geometry if geometry is not None else (None, None)
    if aim is not None and form.antenna_yaw:
        phi = np.asarray(wrap_angle(phi - aim[cells.antenna[use]]), dtype=float)
    reader = cells.reader[use]
    n_positions = max(1, np.unique(cells.position[use]).size)
    ridge_weight = form.ridge * float(w.sum()) / n_positions
    design = _Design()
    fixed = np.zeros(y.shape)  # contributions of terms kept, not fitted
    knots_of: dict[str, Sequence[float]] = {}
    fitted: dict[str, list[str]] = {}
    kept: dict[str, PathLossModel] = {}
    for i, rid in enumerate(readers):
        m = reader == i
        if not m.any():
            continue
        base = previous.get(rid) or RssiModel()
        kept[rid] = base
        fitted[rid] = []
        design.add(f"{rid}/level", m.astype(float))
        unit = _unit_log_distance(d, d0_m) * m
        if np.ptp(np.log10(d[m])) > _MIN_LOG_DISTANCE_SPREAD:
            design.add(f"{rid}/q", unit, *_Q_BOUNDS)
            fitted[rid].append("q")
        else:
            fixed += base.q * unit
        if np.max(np.abs(np.degrees(phi[m]))) >= _MIN_ANGLE_SPREAD_DEG:
            own, knots = form.loss_basis(phi[m])  # knots from this reader's angles
            basis = np.zeros((y.size, own.shape[1]))
            basis[m] = own
            knots_of[rid] = knots
            lo = 0.0 if form.angle != "tabulated" else -np.inf
            design.add(f"{rid}/angle", -basis, lo)
            fitted[rid].append("angle_loss")
        else:
            fixed -= np.where(m, base.angle_loss.loss_db(phi), 0.0)
    groups: dict[str, tuple[FloatArray, IntArray, NDArray[np.bool_]]] = {}
    if "antenna" in form.groups:
        for i, rid in enumerate(readers):
            m = reader == i
            levels, inv = _levels(cells.antenna[use][m])
            groups[f"{rid}/antenna"] = (levels.astype(float), inv, m)
    if "channel" in form.groups:
        for i, rid in enumerate(readers):
            m = (reader == i) & np.isfinite(cells.channel_mhz[use])
            levels_f, inv = _channel_levels(cells.channel_mhz[use][m])
            groups[f"{rid}/channel"] = (levels_f, inv, m)
    if "tag" in form.groups:
        levels, inv = _levels(cells.tag[use])
        groups["tag"] = (levels.astype(float), inv, np.ones(y.shape, bool))
    for name, (levels_f, inv, m) in groups.items():
        k = len(levels_f)
        if k < 2:
            continue
        rows, e = _effects(inv, k)
        cols = np.zeros((y.size, k - 1))
        cols[m] = rows
        design.add(name, cols)
        design.penalties.append((design.slots[name], e, ridge_weight))
        owner, _, group = name.rpartition("/")
        for rid in [owner] if owner else list(fitted):
            fitted[rid].append(f"{group}_offsets")
    tag_ridge = form.tag_angle_ridge * float(w.sum()) / n_positions
    tag_knots = _add_tag_angle(design, form, cells.tag[use], phi, tag_ridge)
    if "tag/angle" in design.slots:
        for rid in fitted:
            fitted[rid].append("tag_angle_loss")
    if form.tag_pattern and tag_yaw is not None and cells.bearing_rad is not None:
        unit = TagPattern(yaw_deg=tag_yaw).loss_db(cells.bearing_rad[use])
        design.add("tag/pattern", -unit, 0.0)  # its coefficient: the scale, >= 0
        for rid in fitted:
            fitted[rid].append("tag_pattern")
    if aim is not None and form.antenna_yaw:
        for rid in fitted:
            fitted[rid].append("boresight_offsets")
    x = np.column_stack(design.columns)
    reflectors: dict[str, tuple[Reflector, ...]] = {}
    carrier = {
        rid: _carrier_mhz(cells.channel_mhz[use][reader == i]) for i, rid in enumerate(readers)
    }
    if form.reflectors:
        where = (d, phi, cells.channel_mhz[use], reader)
        reflectors = _fit_reflectors(x, w, y - fixed, design, where, readers, carrier, form)
        fixed = fixed + _multipath(reflectors, carrier, where, readers)
        for rid in reflectors:
            fitted[rid].append("reflectors")
    beta = _solve(x, w, y - fixed, design, stabilise=True)
    sigma_fit: dict[str, float] = {}
    if truncation_floor_dbm:
        beta, sigma_fit = _refine_truncated(
            survey, cells, use, x, fixed, design, beta, readers, truncation_floor_dbm
        )
    cal = _assemble(
        survey,
        cells,
        use,
        design,
        beta,
        groups,
        readers,
        kept,
        knots_of,
        fitted,
        form,
        d0_m,
        sigma_fit,
        reflectors,
        carrier,
        tag_knots,
    )
    if aim is not None and form.antenna_yaw:
        seen = np.unique(cells.antenna[use]).tolist()
        offsets = {survey.antennas[i]: float(np.degrees(aim[i])) for i in seen}
        cal = replace(cal, boresight_offsets_deg=offsets)
    if "tag/pattern" in design.slots and tag_yaw is not None:
        pattern = TagPattern(yaw_deg=tag_yaw, scale=float(beta[design.slots["tag/pattern"]][0]))
        tags = np.unique(cells.tag[use]).tolist()
        cal = replace(cal, tag_patterns={survey.tags[t]: pattern for t in tags})
    return cal


_TAG_YAW_GRID_DEG = tuple(float(v) for v in np.arange(0.0, 180.0, 15.0))
_AIM_GRID_DEG = (0.0, -10.0, 10.0, -20.0, 20.0, -30.0, 30.0)
_AIM_LIMIT_DEG = 45.0
_REFINE_STEPS_DEG = (5.0, 2.5, 1.25)


def _line_search(
    f: Callable[[float], float],
    grid: Sequence[float],
    *,
    period: float | None = None,
    limit: float = math.inf,
) -> float:
    """The argmin of ``f`` over ``grid`` (first wins ties), refined by trying the best
    point +- each of :data:`_REFINE_STEPS_DEG` in turn; angles wrap by ``period`` or are
    clipped to ``+-limit``. Deterministic."""
    scored = [(f(v), v) for v in grid]
    best_f, best = min(scored, key=lambda t: t[0])
    for step in _REFINE_STEPS_DEG:
        for cand in (best - step, best + step):
            v = cand % period if period is not None else float(np.clip(cand, -limit, limit))
            value = f(v)
            if value < best_f - 1e-12:
                best_f, best = value, v
    return float(best)


def _fit_geometry(
    survey: Survey,
    cells: _Cells,
    use: NDArray[np.bool_],
    form: ModelForm,
    previous: Mapping[str, RssiModel] | None,
    d0_m: float,
    truncation_floor_dbm: Mapping[str, float] | None,
) -> RssiCalibration:
    """A form with geometry terms: the tags' axis (one yaw shared by the tags, modulo
    180 deg: a dipole is symmetric) by a grid every 15 deg, and each antenna's boresight
    offset (within +-45 deg of its stated aim, coordinate-wise, two passes when there are
    several) by a grid every 10 deg, each refined to 1.25 deg; the criterion is the fit's
    weighted squared error with the linear terms refitted at every point (a profile
    likelihood) and the reflectors left out (they are then fitted once, at the chosen
    geometry). Every other term is then fitted as for any form."""
    linear = replace(form, reflectors=())
    sub = cells.as_survey(survey, use)
    y, w = cells.mean[use], cells.count[use]

    def sse(aim: FloatArray, yaw: float | None) -> float:
        cal = _fit_cells(survey, cells, use, linear, previous, d0_m, geometry=(aim, yaw))
        return float(np.sum(w * (y - cal.predict(sub)) ** 2))

    aim = np.zeros(len(survey.antennas))
    yaw: float | None = None
    if form.tag_pattern:
        yaw = _line_search(lambda v: sse(aim, v), _TAG_YAW_GRID_DEG, period=180.0)
    if form.antenna_yaw:
        present = np.unique(cells.antenna[use]).tolist()
        for _ in range(1 if len(present) == 1 else 2):
            for i in present:

                def at(v: float, i: int = i) -> float:
                    trial = aim.copy()
                    trial[i] = math.radians(v)
                    return sse(trial, yaw)

                aim[i] = math.radians(_line_search(at, _AIM_GRID_DEG, limit=_AIM_LIMIT_DEG))
        if yaw is not None:  # the axis again, with the antennas' aim found
            yaw = _line_search(lambda v: sse(aim, v), (yaw,), period=180.0)
    return _fit_cells(
        survey, cells, use, form, previous, d0_m, truncation_floor_dbm, geometry=(aim, yaw)
    )


def _add_tag_angle(
    design: _Design, form: ModelForm, tag: IntArray, phi: FloatArray, ridge_weight: float
) -> tuple[NDArray[np.int64], tuple[float, ...]]:
    """Columns of the per-tag angle loss (``form.tag_angle_step_deg``): per knot of a
    table in ``|phi|`` or signed ``phi`` (``form.tag_angle_symmetric``), the tags'
    deviations in sum-to-zero coding, shrunk by ``ridge_weight``; none with fewer than 2 tags
    or no angle off boresight. Returns the tag levels and knots."""
    levels, inv = _levels(tag)
    if (
        form.tag_angle_step_deg <= 0
        or "tag" not in form.groups
        or len(levels) < 2
        or np.max(np.abs(np.degrees(phi)), initial=0.0) < _MIN_ANGLE_SPREAD_DEG
    ):
        return levels, ()
    table = ModelForm(
        "tabulated", step_deg=form.tag_angle_step_deg, symmetric=form.tag_angle_symmetric
    )
    basis, knots = table.loss_basis(phi)
    rows, e = _effects(inv, len(levels))
    cols = np.concatenate([-basis[:, j : j + 1] * rows for j in range(basis.shape[1])], axis=1)
    design.add("tag/angle", cols)
    design.penalties.append(
        (design.slots["tag/angle"], np.kron(np.eye(basis.shape[1]), e).astype(float), ridge_weight)
    )
    return levels, tuple(knots)


def _carrier_mhz(channel_mhz: FloatArray) -> float:
    """The mean of the channels seen (the multipath term's carrier for reads without one)."""
    known = channel_mhz[np.isfinite(channel_mhz)]
    return float(np.mean(known)) if known.size else RssiModel().frequency_mhz


Geometry = tuple[FloatArray, FloatArray, FloatArray, IntArray]
"""Per cell: distance, angle, channel (MHz, NaN unknown) and reader index."""

_REFLECTION_MAX = 0.95
_PLANE_DISTANCE_M = (0.05, 10.0)
_START_DISTANCES_M = tuple(float(v) for v in np.geomspace(0.1, 5.0, 16))
_START_AZIMUTHS_RAD = tuple(float(v) for v in np.linspace(-np.pi, np.pi, 8, endpoint=False))
_FIRST_ORDER_DB = 40.0 / math.log(10.0)
"""``2 x 20 log10 |1 + z| ~ (40 / ln 10) Re z`` for a weak reflection: the grid's start."""
_N_REFINED_STARTS = 2


def _reflectors_of(form: ModelForm, theta: FloatArray) -> tuple[Reflector, ...]:
    """Reflectors from one reader's parameters: floor (D, |G|, arg G), wall (D, az, |G|,
    arg G)."""
    out, j = [], 0
    for kind in form.reflectors:
        if kind == "floor":
            dist, az, el, (rho, psi) = theta[j], 0.0, -90.0, theta[j + 1 : j + 3]
            j += 3
        else:
            dist, az, el, (rho, psi) = theta[j], np.degrees(theta[j + 1]), 0.0, theta[j + 2 : j + 4]
            j += 4
        out.append(
            Reflector(
                distance_m=float(dist),
                normal_azimuth_deg=float((az + 180.0) % 360.0 - 180.0),
                normal_elevation_deg=el,
                reflection_coeff=float(np.clip(rho, 0.0, 1.0)),
                reflection_phase_rad=float((psi + np.pi) % (2.0 * np.pi) - np.pi),
            )
        )
    return tuple(out)


def _multipath(
    reflectors: Mapping[str, tuple[Reflector, ...]],
    carrier: Mapping[str, float],
    geometry: Geometry,
    readers: tuple[str, ...],
) -> FloatArray:
    """Per cell, its reader's multipath term (``PathLossModel.multipath_db``, the one
    definition)."""
    d, phi, chan, reader = geometry
    out = np.zeros(d.shape)
    for i, rid in enumerate(readers):
        m = reader == i
        if rid in reflectors and m.any():
            model = PathLossModel(reflectors=reflectors[rid], frequency_mhz=carrier[rid])
            out[m] = model.multipath_db(d[m], phi[m], chan[m])
    return out


def _fit_reflectors(
    x: FloatArray,
    w: FloatArray,
    y: FloatArray,
    design: _Design,
    geometry: Geometry,
    readers: tuple[str, ...],
    carrier: Mapping[str, float],
    form: ModelForm,
) -> dict[str, tuple[Reflector, ...]]:
    """Nonlinear least squares over the reflectors' geometry and coefficients, with the
    linear terms projected out (variable projection, Golub & Pereyra 1973): for given
    reflectors the rest of the model is the weighted, ridge-penalised linear fit. Starts
    from a fixed grid of plane distances (and azimuths), the coefficient at each from the
    first-order (weak-reflection) term, which is linear in it; the best few are refined by
    ``scipy.optimize.least_squares``, so the fit is deterministic."""
    rows = [x * np.sqrt(w)[:, None]]
    for sl, e, lam in design.penalties:
        if lam > 0:
            pen = np.zeros((e.shape[0], x.shape[1]))
            pen[:, sl] = math.sqrt(lam) * e
            rows.append(pen)
    aug = np.vstack(rows)
    q_basis, _ = np.linalg.qr(aug)
    sw = np.sqrt(w)
    n_pen = aug.shape[0] - x.shape[0]
    present = [rid for i, rid in enumerate(readers) if np.any(geometry[3] == i)]
    per = sum(3 if k == "floor" else 4 for k in form.reflectors)

    def residual(theta: FloatArray) -> FloatArray:
        refl = {
            rid: _reflectors_of(form, theta[j * per : (j + 1) * per])
            for j, rid in enumerate(present)
        }
        t = np.concatenate(
            [sw * (y - _multipath(refl, carrier, geometry, readers)), np.zeros(n_pen)]
        )
        return t - q_basis @ (q_basis.T @ t)

    lo: list[float] = []
    hi: list[float] = []
    grids: list[list[tuple[float, float, float]]] = []  # (distance, azimuth, elevation)
    for kind in form.reflectors:
        if kind == "floor":
            lo += [_PLANE_DISTANCE_M[0], 0.0, -np.inf]
            hi += [_PLANE_DISTANCE_M[1], _REFLECTION_MAX, np.inf]
            grids.append([(dd, 0.0, -90.0) for dd in _START_DISTANCES_M])
        else:
            lo += [_PLANE_DISTANCE_M[0], -2 * np.pi, 0.0, -np.inf]
            hi += [_PLANE_DISTANCE_M[1], 2 * np.pi, _REFLECTION_MAX, np.inf]
            grids.append(
                [(dd, float(np.degrees(az)), 0.0) for dd in _START_DISTANCES_M
                 for az in _START_AZIMUTHS_RAD]
            )  # fmt: skip
    neutral = [
        v
        for k in form.reflectors
        for v in ((1.0, 0.0, 0.0) if k == "floor" else (1.0, 0.0, 0.0, 0.0))
    ]
    theta = np.array(neutral * len(present), dtype=float)  # no reflection yet
    d, phi, chan, reader = geometry
    for j, rid in enumerate(present):  # each reader's start from its grid, reflector by reflector
        m = reader == readers.index(rid)
        k_m = (
            2.0
            * np.pi
            * np.where(np.isfinite(chan[m]), chan[m], carrier[rid])
            * 1e6
            / rf.SPEED_OF_LIGHT_M_S
        )
        off = j * per
        for kind, grid in zip(form.reflectors, grids, strict=True):
            width = 3 if kind == "floor" else 4
            t0 = residual(theta)  # this reflector still off (|Gamma| = 0)
            scored = []
            for dist, az, el in grid:  # the first-order term is linear in Gamma: solve it
                plane = Reflector(
                    distance_m=dist,
                    normal_azimuth_deg=az,
                    normal_elevation_deg=el,
                    reflection_coeff=0,
                )
                length = plane.path_length_m(d[m], phi[m])
                amp = _FIRST_ORDER_DB * d[m] / length
                cols = np.zeros((t0.size, 2))
                cols[: d.size][m] = (
                    np.column_stack(
                        [amp * np.cos(k_m * (length - d[m])), amp * np.sin(k_m * (length - d[m]))]
                    )
                    * sw[m][:, None]
                )
                cols -= q_basis @ (q_basis.T @ cols)
                g, *_ = np.linalg.lstsq(cols, t0, rcond=None)
                rho = min(float(np.hypot(*g)), _REFLECTION_MAX)
                start = [dist, rho, float(np.arctan2(g[1], g[0]))]
                if kind == "wall":
                    start.insert(1, float(np.radians(az)))
                scored.append((float(np.sum((t0 - cols @ g) ** 2)), start))
            scored.sort(key=lambda t: t[0])
            best = None
            for _, start in scored[:_N_REFINED_STARTS]:
                trial = theta.copy()
                trial[off : off + width] = start
                res = least_squares(
                    residual, trial, bounds=(lo * len(present), hi * len(present)),
                    x_scale="jac", max_nfev=40, ftol=1e-6, xtol=1e-6,
                )  # fmt: skip
                if best is None or res.cost < best.cost:
                    best = res
            assert best is not None
            theta = best.x
            off += width
    return {
        rid: _reflectors_of(form, theta[j * per : (j + 1) * per]) for j, rid in enumerate(present)
    }


def _solve(
    x: FloatArray, w: FloatArray, y: FloatArray, design: _Design, *, stabilise: bool
) -> FloatArray:
    """Weighted least squares with the design's ridge penalties and bounds.

    Normal equations ``(X'WX + sum lam E'E) beta = X'Wy`` (a few dozen parameters); when a
    bound is violated, the bounded problem on the Cholesky factor (the same objective).
    """
    gram = x.T @ (x * w[:, None])
    rhs = x.T @ (w * y)
    for sl, e, lam in design.penalties:
        if lam > 0:
            gram[sl, sl] += lam * (e.T @ e)
    if stabilise:  # every coefficient but the levels, so unsupported knots stay finite
        levels = {sl.start for name, sl in design.slots.items() if name.endswith("/level")}
        diag = np.array([0.0 if j in levels else 1.0 for j in range(gram.shape[0])])
        gram += np.diag(diag * _STABILISER * float(w.sum()))
    lower, upper = np.array(design.lower), np.array(design.upper)
    try:
        chol = np.linalg.cholesky(gram)
    except np.linalg.LinAlgError:  # rank-deficient without the stabiliser: minimum norm
        return np.clip(np.linalg.lstsq(gram, rhs, rcond=None)[0], lower, upper)
    beta = np.linalg.solve(chol.T, np.linalg.solve(chol, rhs))
    if np.any(beta < lower) or np.any(beta > upper):  # a bound is active: solve with it
        target = np.linalg.solve(chol, rhs)  # |X b - y|_W^2 = |L' b - target|^2 + const
        beta = lsq_linear(chol.T, target, bounds=(lower, upper), method="bvls").x
    return np.asarray(beta, dtype=float)


def _assemble(
    survey: Survey,
    cells: _Cells,
    use: NDArray[np.bool_],
    design: _Design,
    beta: FloatArray,
    groups: Mapping[str, tuple[FloatArray, IntArray, NDArray[np.bool_]]],
    readers: tuple[str, ...],
    kept: Mapping[str, PathLossModel],
    knots_of: Mapping[str, Sequence[float]],
    fitted: Mapping[str, list[str]],
    form: ModelForm,
    d0_m: float,
    sigma: Mapping[str, float],
    reflectors: Mapping[str, tuple[Reflector, ...]],
    carrier: Mapping[str, float],
    tag_knots: tuple[NDArray[np.int64], tuple[float, ...]] = (np.zeros(0, np.int64), ()),
) -> RssiCalibration:
    def offsets(name: str) -> FloatArray:
        levels = groups[name][0]
        if name not in design.slots:
            return np.zeros(len(levels))
        return _effects(np.arange(len(levels)), len(levels))[1] @ beta[design.slots[name]]

    models: dict[str, RssiModel] = {}
    antenna_offsets: dict[AntennaKey, float] = {}
    tag_offsets: dict[str, float] = {}
    for rid in readers:
        if rid not in kept:
            continue
        base = kept[rid]
        q = float(beta[design.slots[f"{rid}/q"]][0]) if f"{rid}/q" in design.slots else base.q
        if f"{rid}/angle" in design.slots:
            loss = form.angle_loss(beta[design.slots[f"{rid}/angle"]], knots_of[rid])
        else:
            loss = base.angle_loss
        channels: dict[float, float] = {}
        if f"{rid}/channel" in groups:
            levels_f = groups[f"{rid}/channel"][0]
            channels = dict(zip(levels_f.tolist(), offsets(f"{rid}/channel").tolist(), strict=True))
        old_sigma = base.sigma_db if isinstance(base, RssiModel) else RssiModel().sigma_db
        models[rid] = RssiModel(
            p_r_d0_dbm=float(beta[design.slots[f"{rid}/level"]][0]),
            d0_m=d0_m,
            q=q,
            angle_loss=loss,
            sigma_db=float(sigma.get(rid, old_sigma)),
            channel_offsets_db=channels,
            reflectors=reflectors.get(rid, ()),
            frequency_mhz=carrier[rid],
        )
        if f"{rid}/antenna" in groups:
            levels = groups[f"{rid}/antenna"][0].astype(int)
            for lvl, off in zip(levels, offsets(f"{rid}/antenna"), strict=True):
                antenna_offsets[survey.antennas[lvl]] = float(off)
    if "tag" in groups:
        levels = groups["tag"][0].astype(int)
        for lvl, off in zip(levels, offsets("tag"), strict=True):
            tag_offsets[survey.tags[lvl]] = float(off)
    tag_angle: dict[str, TabulatedLoss] = {}
    if "tag/angle" in design.slots:
        levels, knots = tag_knots
        k, n = len(knots) - 1, len(levels)  # knot 0 carries no column
        coef = beta[design.slots["tag/angle"]].reshape(k, n - 1)
        per_tag = _effects(np.arange(n), n)[1] @ coef.T  # (tags, knots)
        zero = list(knots).index(0.0)
        for lvl, values in zip(levels, per_tag, strict=True):
            row = [float(v) for v in values]
            tag_angle[survey.tags[int(lvl)]] = TabulatedLoss(
                angles_deg=knots,
                loss_db_values=(*row[:zero], 0.0, *row[zero:]),
                symmetric=form.tag_angle_symmetric,
            )
    return RssiCalibration(
        models=models,
        antenna_offsets_db=antenna_offsets,
        tag_offsets_db=tag_offsets,
        form=form,
        fitted={r: tuple(v) for r, v in fitted.items()},
        tag_angle_loss=tag_angle,
    )


def _refine_truncated(
    survey: Survey,
    cells: _Cells,
    use: NDArray[np.bool_],
    x: FloatArray,
    fixed: FloatArray,
    design: _Design,
    beta0: FloatArray,
    readers: tuple[str, ...],
    floor_dbm: Mapping[str, float],
) -> tuple[FloatArray, dict[str, float]]:
    """Maximum likelihood of a Gaussian truncated below at each reader's floor.

    The density of a logged read is ``phi(z) / (s (1 - Phi(a)))``, so
    ``-log L = sum n [log s + z^2 / 2 + log(1 - Phi(a))]`` with ``z = (y - mu) / s`` and
    ``a = (F - mu) / s``, over the distinct (cell, RSSI) values of the reads.
    """
    cell_of_use = -np.ones(len(cells.count), dtype=np.int64)
    cell_of_use[np.flatnonzero(use)] = np.arange(int(use.sum()))
    row = cell_of_use[cells.index]
    keep = row >= 0
    pairs = np.column_stack([row[keep], survey.rssi_dbm[keep]])
    uniq, counts = np.unique(pairs, axis=0, return_counts=True)
    r_idx = uniq[:, 0].astype(np.int64)
    value = uniq[:, 1]
    n = counts.astype(float)
    xr = x[r_idx]
    fr = fixed[r_idx]
    reader = cells.reader[use][r_idx]
    floor = np.array([floor_dbm.get(readers[i], -np.inf) for i in reader])
    n_beta = beta0.size
    n_r = len(readers)
    resid0 = value - (xr @ beta0 + fr)
    s0 = np.array(
        [math.sqrt(max(np.average(resid0[reader == i] ** 2, weights=n[reader == i]), 1e-4))
         if np.any(reader == i) else 1.0 for i in range(n_r)]
    )  # fmt: skip
    pen = [(sl, e, lam) for sl, e, lam in design.penalties if lam > 0]

    def nll(theta: FloatArray) -> tuple[float, FloatArray]:
        beta, log_s = theta[:n_beta], theta[n_beta:]
        s = np.exp(log_s)[reader]
        mu = xr @ beta + fr
        z = (value - mu) / s
        a = (floor - mu) / s
        log_surv = log_ndtr(-a)
        mills = np.exp(-0.5 * a**2 - 0.5 * math.log(2 * math.pi) - log_surv)
        mills = np.where(np.isfinite(a), mills, 0.0)
        a_term = np.where(np.isfinite(a), a * mills, 0.0)
        f = float(np.sum(n * (np.log(s) + 0.5 * z**2 + log_surv)))
        d_mu = n * (mills - z) / s
        g_beta = xr.T @ d_mu
        g_s = np.bincount(reader, n * (1.0 - z**2 + a_term), minlength=n_r)
        for sl, e, lam in pen:
            v = e @ beta[sl]
            scale = 1.0 / float(np.mean(s) ** 2)
            f += 0.5 * lam * scale * float(v @ v)
            g_beta[sl] += lam * scale * (e.T @ v)
        return f, np.concatenate([g_beta, g_s])

    bounds: list[tuple[float | None, float | None]] = [
        (None if math.isinf(lo) else lo, None if math.isinf(hi) else hi)
        for lo, hi in zip(design.lower, design.upper, strict=True)
    ] + [(math.log(1e-3), None)] * n_r
    theta0 = np.concatenate([beta0, np.log(s0)])
    res = minimize(nll, theta0, jac=True, method="L-BFGS-B", bounds=bounds)
    beta = res.x[:n_beta]
    sig = np.exp(res.x[n_beta:])
    return beta, {readers[i]: float(sig[i]) for i in range(n_r) if np.any(reader == i)}


# ------------------------------------------------------------------ held-out error


@dataclass(frozen=True)
class HeldOut:
    """k-fold predictions of every read and the RMSE they give."""

    prediction: FloatArray  # per read
    rmse_db: float
    rmse_by_reader_db: dict[str, float]


def _rmse(s: Survey, prediction: FloatArray) -> tuple[float, dict[str, float]]:
    err = s.rssi_dbm - prediction  # NaN where a reader had no training reads
    reader = s.reader_index()
    by = {
        rid: float(np.sqrt(np.nanmean(err[reader == i] ** 2)))
        for i, rid in enumerate(s.readers)
        if np.any(reader == i)
    }
    return float(np.sqrt(np.nanmean(err**2))), by


def cross_validate(
    survey: Survey,
    form: ModelForm,
    folds: IntArray,
    *,
    previous: Mapping[str, RssiModel] | None = None,
    d0_m: float = 1.0,
    truncation_floor_dbm: Mapping[str, float] | None = None,
) -> HeldOut:
    """k-fold held-out predictions of one form (``folds``: per read, from
    :func:`position_folds`)."""
    cells = _Cells.of(survey)
    cell_fold = folds[np.unique(cells.index, return_index=True)[1]]
    pred_cell = _cv_cells(survey, cells, cell_fold, form, previous, d0_m, truncation_floor_dbm)
    pred = pred_cell[cells.index]
    total, by = _rmse(survey, pred)
    return HeldOut(pred, total, by)


def _predict_cells(
    cal: RssiCalibration, survey: Survey, cells: _Cells, which: NDArray[np.bool_]
) -> FloatArray:
    sub = cells.as_survey(survey, which)
    return cal.predict(sub)


def _cv_cells(
    survey: Survey,
    cells: _Cells,
    cell_fold: IntArray,
    form: ModelForm,
    previous: Mapping[str, RssiModel] | None,
    d0_m: float,
    truncation_floor_dbm: Mapping[str, float] | None = None,
) -> FloatArray:
    pred = np.empty(len(cells.count))
    for k in np.unique(cell_fold):
        test = cell_fold == k
        cal = _fit_cells(survey, cells, ~test, form, previous, d0_m, truncation_floor_dbm)
        pred[test] = _predict_cells(cal, survey, cells, test)
    return pred


def baseline(survey: Survey, folds: IntArray) -> HeldOut:
    """The constant-power baseline: each reader's mean RSSI over the training folds."""
    pred = np.empty(survey.n_reads)
    reader = survey.reader_index()
    overall = float(np.mean(survey.rssi_dbm))
    for k in np.unique(folds):
        test = folds == k
        train = ~test
        for i in np.unique(reader[test]):
            m = train & (reader == i)
            level = float(np.mean(survey.rssi_dbm[m])) if m.any() else overall
            pred[test & (reader == i)] = level
    total, by = _rmse(survey, pred)
    return HeldOut(pred, total, by)


# ------------------------------------------------------------------ the whole calibration


@dataclass(frozen=True)
class AngleBin:
    """Held-out error of the chosen model in one bin of off-boresight angle."""

    reader: str
    lo_deg: float
    hi_deg: float
    reads: int
    rmse_db: float
    bias_db: float  # mean of (measured - predicted)


@dataclass(frozen=True)
class CalibrationResult:
    """Everything :func:`calibrate` measured, and the model to ship."""

    calibration: RssiCalibration
    heldout: HeldOut  # the chosen form, k-fold
    nested_rmse_db: float  # form chosen inside each outer training set
    nested_rmse_by_reader_db: dict[str, float]
    baseline: HeldOut
    candidates: dict[str, float]  # label -> k-fold RMSE
    without_group_rmse_db: dict[str, float]  # offset group (or tag_angle) -> k-fold RMSE without it
    angle_bins: list[AngleBin]
    fit_rmse_db: float  # in-sample
    n_folds: int
    n_positions: int
    n_reads: int
    truncated: HeldOut | None = None  # the chosen form refined for truncation, if asked
    truncated_calibration: RssiCalibration | None = None
    nested_prediction: FloatArray | None = None  # per read, the nested held-out prediction
    floor_rmse_db: float = float("nan")
    """Spread of the reads about their (position, antenna, tag, channel, geometry) mean: no
    model of those terms predicts single reads better."""
    selection: Selection = "best"
    nested_best_rmse_db: float = float("nan")
    """Nested, with the single best form chosen inside each outer training set (equal to
    ``nested_rmse_db`` for ``selection="best"``)."""
    stack_weights: dict[str, float] = field(default_factory=dict)
    """``selection="stack"``: label -> weight fitted on every read's k-fold predictions."""
    stack_rmse_db: float = float("nan")
    """``selection="stack"``: the k-fold error of those predictions combined with those
    weights (weights fitted on the same predictions: the stack's "chosen form" figure)."""


@dataclass(frozen=True)
class _Choice:
    """What :func:`_choose` found: the best form, every candidate's k-fold RMSE, and each
    candidate's out-of-fold prediction of every cell it scored (NaN elsewhere)."""

    best: ModelForm
    scores: dict[str, float]
    forms: list[ModelForm]
    oof: FloatArray  # cells x forms

    def weights(self, cells: _Cells, use: NDArray[np.bool_]) -> FloatArray:
        """Stacking weights of :attr:`forms` on the cells in ``use``
        (:func:`stack_weights`)."""
        return stack_weights(cells.mean[use], cells.count[use], self.oof[use])


def stack_weights(y: FloatArray, count: FloatArray, prediction: FloatArray) -> FloatArray:
    """Breiman's (1996, "Stacked regressions", Machine Learning 24:49) stacking weights:
    ``w >= 0``, ``sum w = 1``, minimising ``sum_c count_c (y_c - sum_j w_j P_cj)^2`` over
    out-of-fold predictions ``P`` (rows with a NaN prediction are left out). Since the
    weights sum to 1 the objective is ``|| sqrt(count) R w ||^2`` with ``R = y - P``; it is
    solved by non-negative least squares on a Cholesky factor of ``R' C R`` with the sum
    held by a heavily weighted extra row."""
    from scipy.optimize import nnls

    ok = np.all(np.isfinite(prediction), axis=1)
    n_forms = prediction.shape[1]
    if not ok.any():
        return np.full(n_forms, 1.0 / n_forms)
    r = (y[ok, None] - prediction[ok]) * np.sqrt(count[ok])[:, None]
    gram = r.T @ r
    scale = float(np.max(np.diag(gram))) or 1.0
    chol = np.linalg.cholesky(gram + 1e-10 * scale * np.eye(n_forms))
    rho = 1e3 * math.sqrt(scale)
    a = np.vstack([chol.T, np.full((1, n_forms), rho)])
    b = np.zeros(n_forms + 1)
    b[-1] = rho
    w, _ = nnls(a, b, maxiter=50 * n_forms)
    w[w < 1e-6] = 0.0
    total = float(w.sum())
    return w / total if total > 0 else np.full(n_forms, 1.0 / n_forms)


def _choose(
    survey: Survey,
    cells: _Cells,
    cell_fold: IntArray,
    candidates: Sequence[ModelForm],
    previous: Mapping[str, RssiModel] | None,
    d0_m: float,
    use: NDArray[np.bool_] | None = None,
    multipath: Sequence[tuple[ReflectorKind, ...]] = (),
    tag_angle: Sequence[TagAngleForm] = (),
    geometry: Sequence[tuple[GeometryTerm, ...]] = (),
) -> _Choice:
    """The candidate with the lowest k-fold RMSE over the cells in ``use``; then the best
    with each per-tag angle loss of ``tag_angle`` (:data:`TagAngleForm`), the best of those
    with each set of geometry terms in ``geometry``, and the best of those with each reflector
    set in ``multipath``, each kept when it scores lower (stages: the nonlinear fits are tried on
    the best form only, and on the best per-tag form of the other side, ``|phi|`` or signed,
    when the best has a per-tag table)."""
    use = np.ones(len(cells.count), bool) if use is None else use
    scores: dict[str, float] = {}
    forms: list[ModelForm] = []
    oof: list[FloatArray] = []
    best: tuple[float, ModelForm] | None = None
    idx = np.flatnonzero(use)
    n = float(cells.count[idx].sum())

    def score(form: ModelForm) -> float:
        sse = 0.0
        out = np.full(len(cells.count), np.nan)
        for k in np.unique(cell_fold[use]):
            test = use & (cell_fold == k)
            train = use & ~test
            cal = _fit_cells(survey, cells, train, form, previous, d0_m)
            out[test] = pred = _predict_cells(cal, survey, cells, test)
            sse += float(np.sum(cells.count[test] * (cells.mean[test] - pred) ** 2))
        forms.append(form)
        oof.append(out)
        return math.sqrt((sse + float(cells.within_ss[idx].sum())) / n)  # per read

    stages: list[Callable[[ModelForm], list[ModelForm]]] = [
        lambda _: list(candidates),
        lambda top: [
            replace(
                top,
                tag_angle_step_deg=t[0],
                tag_angle_ridge=t[1],
                tag_angle_symmetric=bool(t[2]) if len(t) > 2 else True,
            )
            for t in tag_angle
            if "tag" in top.groups
        ],
        lambda top: [
            replace(top, tag_pattern="tag_pattern" in g, antenna_yaw="antenna_yaw" in g)
            for g in geometry
        ],
        lambda top: [
            replace(f, reflectors=tuple(r)) for f in (top, *other_side(top)) for r in multipath
        ],
    ]
    per_tag: dict[bool, tuple[float, ModelForm]] = {}  # the best per-tag form of each side

    def other_side(top: ModelForm) -> list[ModelForm]:
        """The best per-tag form of the other side (``|phi|`` or signed) than ``top``'s: the
        reflectors are tried on it too, since a plane and the per-tag tables take up parts of
        the same fading, so which side ranks first without the plane need not hold with it."""
        if top.tag_angle_step_deg <= 0:
            return []
        rival = per_tag.get(not top.tag_angle_symmetric)
        return [] if rival is None else [rival[1]]

    for i, stage in enumerate(stages):
        for form in stage(best[1] if best is not None else ModelForm()):
            if form.label in scores:
                continue
            scores[form.label] = value = score(form)
            if best is None or value < best[0] - 1e-12:
                best = (value, form)
            side = per_tag.get(form.tag_angle_symmetric)
            if i == 1 and (side is None or value < side[0] - 1e-12):
                per_tag[form.tag_angle_symmetric] = (value, form)
    assert best is not None
    return _Choice(best[1], scores, forms, np.column_stack(oof))


def _predict_stack(
    survey: Survey,
    cells: _Cells,
    train: NDArray[np.bool_],
    test: NDArray[np.bool_],
    forms: Sequence[ModelForm],
    weights: FloatArray,
    previous: Mapping[str, RssiModel] | None,
    d0_m: float,
) -> FloatArray:
    """The stacked prediction of the ``test`` cells: each form with a weight fitted on the
    ``train`` cells, its predictions combined with ``weights``."""
    pred = np.zeros(int(test.sum()))
    for form, w in zip(forms, weights.tolist(), strict=True):
        if w > 0.0:
            cal = _fit_cells(survey, cells, train, form, previous, d0_m)
            pred += w * _predict_cells(cal, survey, cells, test)
    return pred


def calibrate(
    survey: Survey,
    *,
    candidates: Sequence[ModelForm] | None = None,
    folds: int = 5,
    previous: Mapping[str, RssiModel] | None = None,
    d0_m: float = 1.0,
    truncation_floor_dbm: Mapping[str, float] | None = None,
    angle_bin_deg: float = 10.0,
    fold_order: FoldOrder = "blocks",
    multipath: Sequence[tuple[ReflectorKind, ...]] | None = None,
    tag_angle: Sequence[TagAngleForm] | None = None,
    reflector_stage: ReflectorStage = "last",
    selection: Selection = "best",
    geometry: Sequence[tuple[GeometryTerm, ...]] | None = None,
    measure: bool = True,
) -> CalibrationResult:
    """Choose the form and ridge by k-fold error over positions, fit it on every read, and
    measure it (module docstring): held-out RMSE, a nested estimate, the baseline, each
    candidate's error, what each offset group is worth, and the error per angle bin.

    ``reflector_stage``: ``last`` tries each reflector set of ``multipath`` on the best form
    without reflectors; ``first`` puts the first set in every candidate (the angle-loss
    form, ridge and per-tag loss are then chosen with the plane in the model) and tries the
    other sets, and none, in its place last.

    ``geometry``: the sets of geometry terms (:data:`GEOMETRY_FORMS`) tried on the best form
    after the per-tag stage (default: :data:`DEFAULT_GEOMETRY_FORMS` with the default
    candidates, none with given ones; the tag
    pattern only when the survey gives the tags' bearings and they vary, the antennas' aim
    only when the angles off boresight do).

    ``measure=False`` skips the nested estimate and the without-a-term figures (NaN and
    empty): the choice, the fit and the chosen form's k-fold predictions only, which is all
    a caller that recalibrates once per held-out position needs.

    ``sigma_db`` of each reader's model is its held-out RMSE (the spread of a new read
    about the model's mean, the quantity eq. 3's ``X_sigma`` stands for).

    ``selection``: ``best`` predicts the held-out reads with the form chosen; ``stack``
    with every scored candidate's prediction combined by :func:`stack_weights`, the weights
    fitted on the out-of-fold predictions of the (inner) k-fold, so in the nested estimate
    they are fitted inside each outer training set. The model written is the best single
    form either way (the estimators take one model).
    """
    if survey.n_reads == 0:
        raise ValueError("no reads to calibrate from")
    if multipath is None:  # the default forms and the default reflector sets on the best
        multipath = MULTIPATH_FORMS if candidates is None else ()
    if tag_angle is None:  # likewise the per-tag angle losses (none for a single tag)
        many_tags = np.unique(survey.tag).size > 1
        tag_angle = TAG_ANGLE_FORMS if candidates is None and many_tags else ()
    if geometry is None:
        geometry = DEFAULT_GEOMETRY_FORMS if candidates is None else ()
    geometry = _identifiable_geometry(survey, geometry)
    candidates = list(candidates) if candidates is not None else default_candidates()
    if np.max(np.abs(np.degrees(survey.angle_rad))) < _MIN_ANGLE_SPREAD_DEG:
        # no angle loss is fitted: the forms differ by their ridge and offsets only
        key = {(f.groups, f.ridge, f.reflectors): f for f in reversed(candidates)}
        candidates = list(key.values())[::-1]
        tag_angle = ()  # nor a per-tag angle loss
    if reflector_stage == "first" and multipath:
        candidates = [replace(f, reflectors=tuple(multipath[0])) for f in candidates]
        multipath = [*multipath[1:], ()]
    fold = position_folds(survey.position, folds, fold_order)
    cells = _Cells.of(survey)
    cell_fold = fold[np.unique(cells.index, return_index=True)[1]]
    everything = np.ones(len(cells.count), bool)
    choice = _choose(
        survey, cells, cell_fold, candidates, previous, d0_m, None, multipath, tag_angle, geometry
    )
    best, scores = choice.best, choice.scores
    stacking = selection == "stack"
    weights = choice.weights(cells, everything) if stacking else np.zeros(0)
    pred_best = _cv_cells(survey, cells, cell_fold, best, previous, d0_m)[cells.index]
    rmse, by = _rmse(survey, pred_best)
    heldout = HeldOut(pred_best, rmse, by)
    # nested: the choice made on each outer training set's own k-fold
    nested = np.empty(len(cells.count))
    nested_stack = np.empty(len(cells.count))
    n_outer = int(cell_fold.max()) + 1
    for k in range(n_outer if measure else 0):
        test = cell_fold == k
        inner = _inner_folds(survey, cells, ~test, folds, fold_order)
        inner_choice = choice
        if inner is not None:
            inner_choice = _choose(
                survey,
                cells,
                inner,
                candidates,
                previous,
                d0_m,
                ~test,
                multipath,
                tag_angle,
                geometry,
            )
        cal = _fit_cells(survey, cells, ~test, inner_choice.best, previous, d0_m)
        nested[test] = _predict_cells(cal, survey, cells, test)
        if stacking:
            w = inner_choice.weights(cells, ~test) if inner is not None else weights
            nested_stack[test] = _predict_stack(
                survey, cells, ~test, test, inner_choice.forms, w, previous, d0_m
            )
    if not measure:
        nested[:] = nested_stack[:] = np.nan
    nested_best = _rmse(survey, nested[cells.index])[0] if measure else math.nan
    if stacking:
        nested = nested_stack
    nested_rmse, nested_by = _rmse(survey, nested[cells.index]) if measure else (math.nan, {})
    stack_rmse = (
        _rmse(survey, (choice.oof[:, weights > 0] @ weights[weights > 0])[cells.index])[0]
        if stacking
        else float("nan")
    )
    final = _fit_cells(survey, cells, everything, best, previous, d0_m)
    final = final.with_sigma(by)
    fitted_terms = {t for terms in final.fitted.values() for t in terms}
    without: dict[str, float] = {}
    for group in OFFSET_GROUPS if measure else ():
        if f"{group}_offsets" in fitted_terms:  # a group of one level is no term
            form = best.without(group)
            pred = _cv_cells(survey, cells, cell_fold, form, previous, d0_m)[cells.index]
            without[group] = _rmse(survey, pred)[0]
    if measure and "tag_angle_loss" in fitted_terms:
        form = replace(best, tag_angle_step_deg=0.0)
        pred = _cv_cells(survey, cells, cell_fold, form, previous, d0_m)[cells.index]
        without["tag_angle"] = _rmse(survey, pred)[0]
    fit_rmse = _rmse(survey, final.predict(survey))[0]
    truncated = truncated_cal = None
    if truncation_floor_dbm:
        pred_t = _cv_cells(survey, cells, cell_fold, best, previous, d0_m, truncation_floor_dbm)
        t_rmse, t_by = _rmse(survey, pred_t[cells.index])
        truncated = HeldOut(pred_t[cells.index], t_rmse, t_by)
        truncated_cal = _fit_cells(
            survey,
            cells,
            np.ones(len(cells.count), bool),
            best,
            previous,
            d0_m,
            truncation_floor_dbm,
        )
    return CalibrationResult(
        calibration=final,
        heldout=heldout,
        nested_rmse_db=nested_rmse,
        nested_rmse_by_reader_db=nested_by,
        baseline=baseline(survey, fold),
        candidates=scores,
        without_group_rmse_db=without,
        angle_bins=angle_bins(survey, pred_best, angle_bin_deg),
        fit_rmse_db=fit_rmse,
        n_folds=n_outer,
        n_positions=int(np.unique(survey.position).size),
        n_reads=survey.n_reads,
        truncated=truncated,
        truncated_calibration=truncated_cal,
        nested_prediction=nested[cells.index],
        floor_rmse_db=math.sqrt(float(cells.within_ss.sum()) / survey.n_reads),
        selection=selection,
        nested_best_rmse_db=nested_best,
        stack_weights={
            f.label: float(w)
            for f, w in zip(choice.forms, weights.tolist(), strict=False)  # none: best
            if w
        },
        stack_rmse_db=stack_rmse,
    )


def _identifiable_geometry(
    survey: Survey, geometry: Sequence[tuple[GeometryTerm, ...]]
) -> list[tuple[GeometryTerm, ...]]:
    """The sets of ``geometry`` whose terms the survey can identify: the antennas' aim when
    the angles off boresight reach 5 deg; the tag pattern when some tag's direction to the
    antenna, less its angle off the boresight, spreads by 5 deg or more over its reads. Where
    it does not (one antenna of fixed heading: a track, or a single antenna), the direction
    at the tag is a fixed function of ``phi`` and the pattern is one more angle loss, which
    the angle-loss forms already represent."""
    ok: set[GeometryTerm] = set()
    if np.max(np.abs(np.degrees(survey.angle_rad)), initial=0.0) >= _MIN_ANGLE_SPREAD_DEG:
        ok.add("antenna_yaw")
    if survey.tag_bearing_rad is not None:
        rel = np.asarray(wrap_angle(survey.tag_bearing_rad - survey.angle_rad), dtype=float)
        for t in np.unique(survey.tag).tolist():
            r = rel[survey.tag == t]
            centre = math.atan2(float(np.mean(np.sin(r))), float(np.mean(np.cos(r))))
            spread = np.abs(np.asarray(wrap_angle(r - centre), dtype=float))
            if float(np.degrees(np.max(spread))) >= _MIN_ANGLE_SPREAD_DEG:
                ok.add("tag_pattern")
                break
    return [g for g in geometry if set(g) <= ok]


def error_by(
    survey: Survey, prediction: FloatArray, folds: IntArray
) -> dict[str, dict[str, float]]:
    """RMSE of ``prediction`` per tag (EPC), per outer fold (``fold=K``) and per reader and
    channel (``READER/MHz``): where a held-out error comes from."""
    err = survey.rssi_dbm - prediction

    def by(keys: Sequence[str]) -> dict[str, float]:
        arr = np.asarray(keys)
        return {k: float(np.sqrt(np.nanmean(err[arr == k] ** 2))) for k in dict.fromkeys(keys)}

    readers = survey.readers
    mhz = np.round(survey.channel_mhz, 3).tolist()
    chan = [f"{readers[r]}/{f:g}" for r, f in zip(survey.reader_index().tolist(), mhz, strict=True)]
    return {
        "tag": by([survey.tags[t] for t in survey.tag.tolist()]),
        "fold": by([f"fold={k}" for k in folds.tolist()]),
        "channel": by(chan),
    }


def _inner_folds(
    survey: Survey, cells: _Cells, train: NDArray[np.bool_], k: int, order: FoldOrder
) -> IntArray | None:
    """Folds of the training cells (their positions in log order, dealt as the outer
    folds; -1 elsewhere), or None when they hold fewer than 2 positions."""
    present = set(cells.position[train].tolist())
    positions = [p for p in dict.fromkeys(survey.position.tolist()) if p in present]
    if len(positions) < 2:
        return None
    out = -np.ones(len(cells.count), dtype=np.int64)
    out[train] = _deal(positions, k, order)[cells.position[train]]
    return out


def angle_bins(survey: Survey, prediction: FloatArray, width_deg: float = 10.0) -> list[AngleBin]:
    """Error of ``prediction`` per reader and bin of off-boresight angle."""
    out: list[AngleBin] = []
    deg = np.degrees(survey.angle_rad)
    err = survey.rssi_dbm - prediction
    reader = survey.reader_index()
    edges = np.floor(deg / width_deg) * width_deg
    for i, rid in enumerate(survey.readers):
        m = reader == i
        for lo in np.unique(edges[m]):
            b = m & (edges == lo)
            out.append(
                AngleBin(
                    rid,
                    float(lo),
                    float(lo + width_deg),
                    int(b.sum()),
                    float(np.sqrt(np.mean(err[b] ** 2))),
                    float(np.mean(err[b])),
                )
            )
    return out


# ------------------------------------------------------------------ offsets only


@dataclass(frozen=True)
class OffsetsForm:
    """One candidate of an offsets-only refit: which groups change besides the antennas
    (whose change is the drift of level), and the ridge pulling the changes to 0."""

    groups: frozenset[OffsetGroup] = frozenset(OFFSET_GROUPS)
    ridge: float = 0.0

    @property
    def label(self) -> str:
        """E.g. ``refit=antenna+tag,ridge=1``."""
        names = [g for g in OFFSET_GROUPS if g == "antenna" or g in self.groups]
        return f"refit={'+'.join(names)},ridge={self.ridge:g}"


def offsets_candidates(
    groups: Iterable[OffsetGroup] = (), ridges: Sequence[float] = (0.0, 1.0, 10.0)
) -> list[OffsetsForm]:
    """The antennas alone (their change is free, no ridge), and, for each group in
    ``groups`` and for both when two are given, those changes too with every ridge.

    The default is the antennas alone: a change from one day to the next is a change of
    level (transmit power, cables, temperature), and a short log seen from a few positions
    cannot tell a tag's or channel's change from the multipath of those positions, which a
    k-fold within that log does not see either (``docs/calibration.md``)."""
    extra = sorted(set(groups) - {"antenna"})
    sets: list[frozenset[OffsetGroup]] = [frozenset({"antenna", g}) for g in extra]
    if len(extra) > 1:
        sets.append(frozenset({"antenna", *extra}))
    return [OffsetsForm(frozenset({"antenna"})), *(OffsetsForm(g, r) for g in sets for r in ridges)]


def refit_offsets(
    survey: Survey,
    previous: RssiCalibration,
    form: OffsetsForm | None = None,
) -> RssiCalibration:
    """Refit only the offsets from a (short) new log, keeping ``P_r(d0)``, ``q``, ``L_D``
    and ``sigma`` of ``previous``: new offset = previous offset + change.

    The antennas' changes are free: a common change of level since the first calibration
    (transmit power, cables, the day) goes there. The tags' and channels' changes (those in
    ``form.groups``; the others keep their offsets) have zero mean over the levels seen, so
    the offsets keep one reference, and a ridge worth ``form.ridge`` positions of reads per
    level pulls them to no change.
    """
    form = form or OffsetsForm()
    readers = survey.readers
    missing = [r for r in readers if r not in previous.models]
    if missing:
        raise ValueError(f"no previous RSSI model for reader {missing[0]!r}")
    cells = _Cells.of(survey)
    w = cells.count
    y = cells.mean - previous.predict(cells.as_survey(survey))
    design = _Design()
    lam = form.ridge * float(w.sum()) / max(1, np.unique(cells.position).size)
    ant_levels, ant_inv = _levels(cells.antenna)
    onehot = np.zeros((y.size, len(ant_levels)))
    onehot[np.arange(y.size), ant_inv] = 1.0
    design.add("antenna", onehot)
    tag_levels, tag_inv = _levels(cells.tag)
    if "tag" in form.groups and len(tag_levels) > 1:
        rows, e = _effects(tag_inv, len(tag_levels))
        design.add("tag", rows)
        design.penalties.append((design.slots["tag"], e, lam))
    chan: dict[str, FloatArray] = {}
    for i, rid in enumerate(readers):
        m = (cells.reader == i) & np.isfinite(cells.channel_mhz)
        levels_f, inv = _channel_levels(cells.channel_mhz[m])
        chan[rid] = levels_f
        if "channel" in form.groups and len(levels_f) > 1:
            rows, e = _effects(inv, len(levels_f))
            cols = np.zeros((y.size, len(levels_f) - 1))
            cols[m] = rows
            design.add(f"{rid}/channel", cols)
            design.penalties.append((design.slots[f"{rid}/channel"], e, lam))
    beta = _solve(np.column_stack(design.columns), w, y, design, stabilise=False)

    def change(name: str, n: int) -> FloatArray:
        if name not in design.slots:
            return np.zeros(n)
        return _effects(np.arange(n), n)[1] @ beta[design.slots[name]]

    antenna_offsets = dict(previous.antenna_offsets_db)
    for lvl, delta in zip(ant_levels, beta[design.slots["antenna"]], strict=True):
        key = survey.antennas[int(lvl)]
        antenna_offsets[key] = antenna_offsets.get(key, 0.0) + float(delta)
    tag_offsets = dict(previous.tag_offsets_db)
    for lvl, delta in zip(tag_levels, change("tag", len(tag_levels)), strict=True):
        epc = survey.tags[int(lvl)]
        tag_offsets[epc] = tag_offsets.get(epc, 0.0) + float(delta)
    models = dict(previous.models)
    for rid in readers:
        levels_f = chan[rid]
        if f"{rid}/channel" not in design.slots:
            continue
        old = previous.models[rid]
        new = old.channel_offset_db(levels_f) + change(f"{rid}/channel", len(levels_f))
        table = {
            k: v for k, v in old.channel_offsets_db.items() if np.all(np.abs(levels_f - k) > 1e-3)
        }
        table.update(zip(levels_f.tolist(), new.tolist(), strict=True))
        models[rid] = old.model_copy(update={"channel_offsets_db": table})
    return replace(
        previous, models=models, antenna_offsets_db=antenna_offsets, tag_offsets_db=tag_offsets
    )


@dataclass(frozen=True)
class OffsetsResult:
    """What :func:`calibrate_offsets` measured."""

    calibration: RssiCalibration
    heldout: HeldOut  # the chosen candidate, offsets refitted on the training folds
    nested_rmse_db: float  # the candidate chosen inside each outer training set
    previous_rmse_db: float  # the previous calibration as it was, on every read
    baseline: HeldOut
    candidates: dict[str, float]  # label -> k-fold RMSE
    form: OffsetsForm
    n_folds: int
    n_positions: int
    n_reads: int


def _offsets_cv(
    survey: Survey, previous: RssiCalibration, form: OffsetsForm, fold: IntArray
) -> FloatArray:
    pred = np.full(survey.n_reads, np.nan)
    for k in np.unique(fold[fold >= 0]):
        test = fold == k
        train = (fold >= 0) & ~test
        pred[test] = refit_offsets(survey.subset(train), previous, form).predict(
            survey.subset(test)
        )
    return pred


def _choose_offsets(
    survey: Survey,
    previous: RssiCalibration,
    candidates: Sequence[OffsetsForm],
    fold: IntArray,
) -> tuple[OffsetsForm, dict[str, float]]:
    scores: dict[str, float] = {}
    best: tuple[float, OffsetsForm] | None = None
    used = fold >= 0
    for form in candidates:
        err = (survey.rssi_dbm - _offsets_cv(survey, previous, form, fold))[used]
        score = float(np.sqrt(np.nanmean(err**2)))
        scores[form.label] = score
        if best is None or score < best[0] - 1e-12:
            best = (score, form)
    assert best is not None
    return best[1], scores


def calibrate_offsets(
    survey: Survey,
    previous: RssiCalibration,
    *,
    folds: int = 5,
    candidates: Sequence[OffsetsForm] | None = None,
    fold_order: FoldOrder = "blocks",
) -> OffsetsResult:
    """:func:`refit_offsets` with the candidate (default: the antennas alone,
    :func:`offsets_candidates`) chosen by k-fold error over positions (and a nested
    estimate, as :func:`calibrate`), beside the previous calibration's error on the same
    reads and the constant baseline."""
    candidates = list(candidates) if candidates is not None else offsets_candidates()
    fold = position_folds(survey.position, folds, fold_order)
    best, scores = _choose_offsets(survey, previous, candidates, fold)
    pred = _offsets_cv(survey, previous, best, fold)
    rmse, by = _rmse(survey, pred)
    nested = np.full(survey.n_reads, np.nan)
    _, first = np.unique(survey.position, return_index=True)
    order = [int(p) for p in survey.position[np.sort(first)]]
    for k in np.unique(fold):
        test = fold == k
        inner_positions = [p for p in order if p in set(survey.position[~test].tolist())]
        chosen = best
        if len(inner_positions) >= 2:
            inner = np.full(survey.n_reads, -1, dtype=np.int64)
            inner[~test] = _deal(inner_positions, folds, fold_order)[survey.position[~test]]
            chosen, _ = _choose_offsets(survey, previous, candidates, inner)
        cal = refit_offsets(survey.subset(~test), previous, chosen)
        nested[test] = cal.predict(survey.subset(test))
    return OffsetsResult(
        calibration=refit_offsets(survey, previous, best),
        heldout=HeldOut(pred, rmse, by),
        nested_rmse_db=_rmse(survey, nested)[0],
        previous_rmse_db=_rmse(survey, previous.predict(survey))[0],
        baseline=baseline(survey, fold),
        candidates=scores,
        form=best,
        n_folds=int(fold.max()) + 1,
        n_positions=int(np.unique(survey.position).size),
        n_reads=survey.n_reads,
    )


# ------------------------------------------------------------------ phase


def round_trip_phase_rad(distance_m: FloatArray, channel_mhz: FloatArray) -> FloatArray:
    """``4 pi d f / c``, the phase a backscatter round trip of ``d`` adds (unwrapped)."""
    return 4.0 * np.pi * distance_m * channel_mhz * 1e6 / rf.SPEED_OF_LIGHT_M_S


@dataclass(frozen=True)
class PhaseFit:
    """Per (antenna, channel) phase offsets and their errors (radians)."""

    offsets_rad: dict[AntennaKey, dict[float, float]]
    fit_rms_rad: float  # circular residual RMS on the reads fitted
    heldout_rms_rad: float  # k-fold over positions (reads whose pair was fitted)
    heldout_reads: int
    unpredicted_reads: int  # held-out reads whose (antenna, channel) no training read had
    n_reads: int


def _wrap(a: FloatArray) -> FloatArray:
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _phase_offsets(s: Survey) -> dict[tuple[int, float], float]:
    assert s.phase_rad is not None
    ok = np.isfinite(s.phase_rad) & np.isfinite(s.channel_mhz)
    chan = np.round(s.channel_mhz[ok], 3)
    resid = s.phase_rad[ok] - round_trip_phase_rad(s.distance_m[ok], s.channel_mhz[ok])
    keys = np.column_stack([s.antenna[ok].astype(float), chan])
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    c = np.bincount(inv, np.cos(resid), minlength=len(uniq))
    sn = np.bincount(inv, np.sin(resid), minlength=len(uniq))
    off = np.arctan2(sn, c) % (2.0 * np.pi)
    return {(int(a), float(f)): float(o) for (a, f), o in zip(uniq, off, strict=True)}


def _phase_residual(s: Survey, offsets: Mapping[tuple[int, float], float]) -> FloatArray:
    assert s.phase_rad is not None
    out = np.full(s.n_reads, np.nan)
    ok = np.isfinite(s.phase_rad) & np.isfinite(s.channel_mhz)
    chan = np.round(s.channel_mhz, 3)
    off = np.array(
        [
            offsets.get((int(a), float(f)), np.nan)
            for a, f in zip(s.antenna[ok], chan[ok], strict=True)
        ]
    )
    model = round_trip_phase_rad(s.distance_m[ok], s.channel_mhz[ok]) + off
    out[ok] = _wrap(s.phase_rad[ok] - model)
    return out


def fit_phase_offsets(
    survey: Survey, *, folds: int = 5, fold_order: FoldOrder = "blocks"
) -> PhaseFit:
    """Phase offset per (antenna, channel): circular mean of ``phase - 4 pi d f / c``, with
    its circular residual RMS in sample and k-fold over positions."""
    if survey.phase_rad is None or not np.any(np.isfinite(survey.phase_rad)):
        raise ValueError("phase_rad: the reads carry no phase")
    offsets = _phase_offsets(survey)
    fit_res = _phase_residual(survey, offsets)
    fold = position_folds(survey.position, folds, fold_order)
    held = np.full(survey.n_reads, np.nan)
    for k in np.unique(fold):
        test = fold == k
        held[test] = _phase_residual(survey.subset(test), _phase_offsets(survey.subset(~test)))
    has_phase = np.isfinite(survey.phase_rad) & np.isfinite(survey.channel_mhz)
    predicted = np.isfinite(held)
    by_antenna: dict[AntennaKey, dict[float, float]] = {}
    for (a, f), o in sorted(offsets.items()):
        by_antenna.setdefault(survey.antennas[a], {})[f] = o
    return PhaseFit(
        offsets_rad=by_antenna,
        fit_rms_rad=float(np.sqrt(np.nanmean(fit_res**2))),
        heldout_rms_rad=float(np.sqrt(np.mean(held[predicted] ** 2)))
        if predicted.any()
        else math.nan,
        heldout_reads=int(predicted.sum()),
        unpredicted_reads=int((has_phase & ~predicted).sum()),
        n_reads=int(has_phase.sum()),
    )


UNIFORM_PHASE_RMS_RAD = math.pi / math.sqrt(3.0)
"""Circular residual RMS of a phase that the model does not predict at all (uniform)."""


# ------------------------------------------------------------------ read / no-read


ReadModelCriterion = Literal["disagreements", "likelihood"]
"""How :func:`fit_read_model` scores a reflection loss: eq. 2's count of disagreements with
one threshold, or the probit likelihood with a threshold per survey tag."""

#: Reflection losses per bounce tried by the likelihood fit, dB (0 to 10 in 0.5 dB steps).
LIKELIHOOD_REFLECTION_LOSSES_DB = tuple(0.5 * k for k in range(21))


@dataclass(frozen=True)
class ReadModelFit:
    """Deyle's forward-link threshold and reflection loss fitted to read/no-read attempts."""

    identifiable: bool
    reason: str
    tag_threshold_dbm: float | None = None
    threshold_interval_dbm: tuple[float, float] | None = None
    reflection_loss_db: float | None = None
    reflection_candidates_db: tuple[float, ...] = ()
    disagreement_share: float | None = None
    attempts: int = 0
    reads: int = 0
    power_levels: int = 0
    criterion: ReadModelCriterion = "disagreements"
    #: likelihood: the std of the margin's noise (fading, pattern, per-read spread), dB
    read_noise_db: float | None = None
    #: likelihood: each survey tag's threshold, dBm (index of ``tag``)
    tag_thresholds_dbm: tuple[float, ...] = ()


def _probit_fit(
    margin: FloatArray, read: NDArray[np.bool_], tag: IntArray, n_tags: int
) -> tuple[float, FloatArray, float]:
    """Maximum likelihood of ``P(read) = Phi((margin - delta_t) / s)``: the log-likelihood,
    each tag's threshold shift ``delta_t`` and ``s`` (dB). A probit GLM in ``a_t = -delta_t /
    s`` and ``b = 1 / s``, whose log-likelihood is concave (McCullagh & Nelder, Sec. 4.3)."""
    sign = np.where(read, 1.0, -1.0)
    counts = np.bincount(tag, minlength=n_tags).astype(float)

    def nll(p: FloatArray) -> tuple[float, FloatArray]:
        z = sign * (p[tag] + p[-1] * margin)
        log_cdf = log_ndtr(z)
        ratio = np.exp(-0.5 * z * z - 0.5 * math.log(2.0 * math.pi) - log_cdf)  # phi / Phi
        g = -sign * ratio
        grad = np.concatenate([np.bincount(tag, weights=g, minlength=n_tags), [g @ margin]])
        return float(-log_cdf.sum()), grad

    b0 = 1.0 / max(float(np.std(margin)), 1.0)
    x0 = np.concatenate([np.zeros(n_tags), [b0]])
    bounds = [(None, None)] * n_tags + [(1e-3, None)]
    res = minimize(nll, x0, jac=True, method="L-BFGS-B", bounds=bounds)
    a, b = res.x[:-1], float(res.x[-1])
    delta = np.where(counts > 0, -a / b, 0.0)
    return -float(res.fun), delta, 1.0 / b


def fit_read_model(
    config: object,
    tag_xy: FloatArray,
    antenna: IntArray,
    tx_power_dbm: FloatArray,
    read: NDArray[np.bool_],
    *,
    reflection_losses_db: Iterable[float] | None = None,
    criterion: ReadModelCriterion = "disagreements",
    tag: IntArray | None = None,
) -> ReadModelFit:
    """Fit ``P_th`` (the cable loss and tag gain kept) and the reflection loss of a
    :class:`~rfidloc.core.estimators.uhf_tag_pf.UhfTagFilterConfig` to attempts at known tag
    positions (robot frame, one row per attempt).

    For each reflection loss the attempt's margin ``P_rdr - P_required`` is computed with the
    filter's own forward link (``UhfTagFilter.required_tx_dbm``). ``disagreements`` (losses
    0-10 dB, coarse): the threshold shift that disagrees with the fewest outcomes (eq. 2's
    count) is found exactly by sorting margins; the reflection loss only when it changes the
    count. ``likelihood`` (0-10 dB in 0.5 dB steps): ``P(read) = Phi((margin - delta_t) /
    s)``, a threshold shift ``delta_t`` per survey tag (``tag``: its index per attempt), so
    that tags of unlike sensitivity do not bias the shared reflection loss; the loss of the
    highest profile likelihood is kept, the threshold is the survey tags' mean, and the
    candidates are the losses within 1.92 of the best log-likelihood (a 95 % profile
    interval), the reflection loss identified when that excludes some.
    Not identifiable without both reads and misses.
    """
    from rfidloc.core.estimators.uhf_tag_pf import UhfTagFilter, UhfTagFilterConfig

    if not isinstance(config, UhfTagFilterConfig):
        raise TypeError("config must be a UhfTagFilterConfig")
    read = np.asarray(read, dtype=bool)
    tx = np.asarray(tx_power_dbm, dtype=float)
    n = read.size
    levels = int(np.unique(tx).size)
    counts = ReadModelFit(
        False, "", attempts=n, reads=int(read.sum()), power_levels=levels, criterion=criterion
    )
    if n == 0:
        return replace(counts, reason="no read attempts with a transmit power")
    if read.all():
        return replace(
            counts, reason="every attempt read the tag: the threshold is bounded on one side only"
        )
    if not read.any():
        return replace(counts, reason="no attempt read the tag")
    if reflection_losses_db is None:
        reflection_losses_db = (
            LIKELIHOOD_REFLECTION_LOSSES_DB
            if criterion == "likelihood"
            else (0.0, 1.0, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0)
        )

    def margin_at(loss: float) -> FloatArray:
        cfg = config.model_copy(update={"reflection_loss_db": float(loss)})
        required = UhfTagFilter(cfg, seed=0).required_tx_dbm(tag_xy)
        return np.asarray(tx - required[np.arange(n), antenna], dtype=float)

    p_th = config.tag_threshold_dbm
    if criterion == "likelihood":
        tags = np.zeros(n, dtype=np.int64) if tag is None else np.asarray(tag, dtype=np.int64)
        n_tags = int(tags.max()) + 1
        fits = [(loss, margin_at(loss)) for loss in reflection_losses_db]
        scored = [(m, *_probit_fit(m, read, tags, n_tags)) for _, m in fits]
        best = int(np.argmax([f[1] for f in scored]))
        margin, loglik, delta, noise = scored[best]
        loss = float(fits[best][0])
        near = tuple(
            float(f[0]) for f, sc in zip(fits, scored, strict=True) if sc[1] >= loglik - 1.92
        )
        seen = np.bincount(tags, minlength=n_tags) > 0
        identified = len(near) < len(fits)
        wrong = int(np.sum((margin >= delta[tags]) != read))
        return replace(
            counts,
            identifiable=True,
            reason="threshold per survey tag and reflection loss by probit likelihood"
            + ("" if identified else "; reflection loss not identified (no effect)"),
            tag_threshold_dbm=p_th + float(np.mean(delta[seen])),
            threshold_interval_dbm=(
                p_th + float(delta[seen].min()),
                p_th + float(delta[seen].max()),
            ),
            reflection_loss_db=loss if identified else None,
            reflection_candidates_db=near,
            disagreement_share=wrong / n,
            read_noise_db=noise,
            tag_thresholds_dbm=tuple(float(p_th + d) for d in delta),
        )
    results: list[tuple[int, float, float, float]] = []
    for loss in reflection_losses_db:
        margin = margin_at(loss)
        order = np.argsort(margin)
        m_sorted = margin[order]
        r_sorted = read[order]
        # threshold shift delta between m_sorted[i-1] and m_sorted[i]: predicted read iff
        # margin >= delta; wrong = reads below + misses at or above
        reads_below = np.concatenate([[0], np.cumsum(r_sorted)])
        misses_above = np.concatenate([np.cumsum((~r_sorted)[::-1])[::-1], [0]])
        wrong = reads_below + misses_above
        best = int(wrong.min())
        at = np.flatnonzero(wrong == best)  # delta in (m_sorted[i - 1], m_sorted[i]]
        lo = m_sorted[at[0] - 1] if at[0] > 0 else m_sorted[0] - 1.0
        hi = m_sorted[at[-1]] if at[-1] < n else m_sorted[-1] + 1.0
        results.append((best, float(loss), float(lo), float(hi)))
    best_count = min(r[0] for r in results)
    winners = [r for r in results if r[0] == best_count]
    chosen = winners[len(winners) // 2]
    _, loss, lo, hi = chosen
    reflection_identified = len(winners) < len(results)
    return replace(
        counts,
        identifiable=True,
        reason="threshold from reads and misses"
        + ("" if reflection_identified else "; reflection loss not identified (no effect)"),
        tag_threshold_dbm=p_th + 0.5 * (lo + hi),
        threshold_interval_dbm=(p_th + lo, p_th + hi),
        reflection_loss_db=loss if reflection_identified else None,
        reflection_candidates_db=tuple(r[1] for r in winners),
        disagreement_share=best_count / n,
    )


def residual_fields(
    fitted: RssiCalibration, s: Survey, antennas: Sequence[AntennaKey]
) -> tuple[dict[AntennaKey, ResidualField], float]:
    """Per antenna of ``antennas`` the survey saw (fixed ones: the field is a function of the
    tag's world position), the residual field (:mod:`rfidloc.core.residual_field`) of
    ``fitted``'s mean residual in each (position, tag) cell, the hyperparameters shared by
    those antennas and fitted by marginal likelihood; and its log-likelihood gain over the
    nugget alone (none, and 0, when no antenna has 3 cells). Needs ``s.tag_xy``."""
    if s.tag_xy is None:
        raise ValueError("residual field: the survey gives no tag positions")
    keys = [a for a in antennas if a in s.antennas]
    index = np.array([keys.index(a) if a in keys else -1 for a in s.antennas])[s.antenna]
    m = index >= 0
    if not m.any():
        return {}, 0.0
    resid = s.rssi_dbm - fitted.predict(s)
    cell = s.position.astype(np.int64) * len(s.tags) + s.tag
    groups = cell_means(s.tag_xy[m], index[m], cell[m], resid[m])
    if not any(y.size >= 3 for _, y in groups):  # too few points for any field
        return {}, 0.0
    fields, gain = fit_fields(groups)
    return {k: f for k, f in zip(keys, fields, strict=False) if f is not None}, gain
