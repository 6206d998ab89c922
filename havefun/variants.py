"""The runs of the paper's protocol: shot counts, the paper's λ_sds, and the workflow's variants.

Pure Python (no torch, no numpy): the workflow (rules/common.smk) imports it when Snakemake builds
the DAG, and :mod:`havefun.tables` reads the same table back to name the rows of a table.

A *variant* is what sets a run apart beyond its subject, method and shots: λ_sds (the prior's
guidance), λ_lap, the normal and depth losses, ``optim.seed`` and the estimator inputs (simulated,
or the noise-free "oracle" subject). :class:`Variant` holds those settings; its :attr:`~Variant.name`
is the run's folder under ``results/`` (and its ``tag``), :func:`parse_variant` the one way back
from a name, and :attr:`~Variant.overrides` the Hydra overrides of ``python -m havefun.reconstruct``.
Names are canonical, so one run serves every table that needs it: a setting equal to a default is
left out of the name (``"base"``: no guidance, both losses, the kind's λ_lap, seed 0), and
:data:`ABLATIONS` gives each table's rows the paper's names.
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, replace
from typing import Iterable, Optional

__all__ = [
    "MAX_SHOTS",
    "check_shots",
    "PAPER_LAMBDA_SDS",
    "default_lambda_sds",
    "Variant",
    "parse_variant",
    "comparison_variant",
    "Row",
    "Ablation",
    "ABLATIONS",
    "shell_quote",
]

# ------------------------------------------------------------------------------------------ shots
#: training images per benchmark subject (havefun.data.benchmark: one every 45°); a run with N shots
#: uses the first N, 1 <= N <= MAX_SHOTS. Also in workflow/schemas/config.schema.yaml (``maximum``).
MAX_SHOTS = 8


def check_shots(n, what: str = "shots") -> int:
    """``n`` as an int in ``1..MAX_SHOTS``; a ValueError naming ``what`` otherwise."""
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or not 1 <= int(n) <= MAX_SHOTS:
        raise ValueError(f"{what} must be in 1..{MAX_SHOTS}, got {n!r}")
    return int(n)


# ------------------------------------------------------------------------------------------ λ_sds
#: the paper's λ_sds per shot count (Sec. 4.3, "Effect of few-shot guidance")
PAPER_LAMBDA_SDS = {2: 0.05, 4: 0.01, 8: 0.01}


def default_lambda_sds(n_shots: int) -> float:
    """The paper's λ_sds for ``n_shots`` training images: 0.05 (2), 0.01 (4), 0.01 (8).

    Other shot counts take the value of the nearest paper setting at or below (1 shot → 0.05,
    3 → 0.05, 5–7 → 0.01, >8 → 0.01).
    """
    if isinstance(n_shots, bool) or not isinstance(n_shots, numbers.Integral) or n_shots < 1:
        raise ValueError(f"default_lambda_sds(): n_shots must be a positive int, got {n_shots!r}")
    n = int(n_shots)
    if n in PAPER_LAMBDA_SDS:
        return PAPER_LAMBDA_SDS[n]
    below = [k for k in PAPER_LAMBDA_SDS if k <= n]
    return PAPER_LAMBDA_SDS[max(below)] if below else PAPER_LAMBDA_SDS[min(PAPER_LAMBDA_SDS)]


# --------------------------------------------------------------------------------------- variants
#: the loss settings a name starts with: (normal loss on, depth loss on) -> word
_LOSS_WORDS = {(True, True): "base", (True, False): "normal", (False, True): "depth", (False, False): "none"}
_WORD_LOSSES = {**{w: k for k, w in _LOSS_WORDS.items()}, "normal_depth": (True, True)}


def _num(x: float) -> str:
    """A float as a name writes it: ``0.01``, ``1`` (not ``1.0``), ``1e-05``."""
    s = repr(float(x))
    return s[:-2] if s.endswith(".0") else s


@dataclass(frozen=True)
class Variant:
    """One run setting beyond (subject, method, shots).

    Attributes:
        lambda_sds: the prior's weight (``loss.lambda_sds``); 0 = no guidance (the run needs no prior).
        lap: ``loss.lap``; None = the subject kind's default (hand: 1).
        normal, depth: the normal and depth losses on (off: ``loss.normal=0`` / ``loss.depth=0``).
        seed: ``optim.seed`` (0: the default).
        oracle: reconstruct from the noise-free estimator inputs (the subject generated at noise 0:
            an input of the run, not an override).
    """

    lambda_sds: float = 0.0
    lap: Optional[float] = None
    normal: bool = True
    depth: bool = True
    seed: int = 0
    oracle: bool = False

    def __post_init__(self) -> None:
        if float(self.lambda_sds) < 0:
            raise ValueError(f"Variant: lambda_sds must be >= 0, got {self.lambda_sds}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or self.seed < 0:
            raise ValueError(f"Variant: seed must be an int >= 0, got {self.seed!r}")

    @property
    def name(self) -> str:
        """The canonical name: the loss word (``base`` | ``normal`` | ``depth`` | ``none``), then
        ``sds<λ>``, ``lap<λ>``, ``seed<N>``, ``oracle`` joined by ``_``, each only when not the
        default; ``base`` is left out before another token (``sds0.01_seed1``)."""
        word = _LOSS_WORDS[(self.normal, self.depth)]
        tokens = []
        if float(self.lambda_sds) != 0:
            tokens.append(f"sds{_num(self.lambda_sds)}")
        if self.lap is not None:
            tokens.append(f"lap{_num(self.lap)}")
        if self.seed:
            tokens.append(f"seed{int(self.seed)}")
        if self.oracle:
            tokens.append("oracle")
        if word == "base":
            return "_".join(tokens) or "base"
        return "_".join([word, *tokens])

    @property
    def guided(self) -> bool:
        """Whether the run distils the prior (λ_sds > 0)."""
        return float(self.lambda_sds) > 0

    @property
    def overrides(self) -> list[str]:
        """The Hydra overrides of ``havefun.reconstruct`` this variant adds to the run's own."""
        out = []
        if not self.normal:
            out.append("loss.normal=0")
        if not self.depth:
            out.append("loss.depth=0")
        if self.guided:
            out.append(f"loss.lambda_sds={float(self.lambda_sds)}")
        if self.lap is not None:
            out.append(f"loss.lap={float(self.lap)}")
        if self.seed:
            out.append(f"optim.seed={int(self.seed)}")
        return out

    def with_seed(self, seed: int) -> "Variant":
        return replace(self, seed=int(seed))


def parse_variant(name: str, strict: bool = True) -> Variant:
    """The :class:`Variant` of a name (the inverse of :attr:`Variant.name`).

    ``strict`` (the workflow): a ValueError for an unknown token or a name that is not canonical
    (another spelling of a run that has its own name, e.g. ``sds0`` for ``base``). Not strict (the
    tables, reading the ``tag`` of any run): unknown or malformed tokens are ignored.
    """
    s = str(name)
    losses, rest = (True, True), s
    for word in sorted(_WORD_LOSSES, key=len, reverse=True):
        if s == word or s.startswith(word + "_"):
            losses, rest = _WORD_LOSSES[word], s[len(word) + 1:]
            break
    kw: dict = {"normal": losses[0], "depth": losses[1]}
    for tok in (t for t in rest.split("_") if t):
        try:
            if tok.startswith("sds"):
                kw["lambda_sds"] = float(tok[3:])
            elif tok.startswith("lap"):
                kw["lap"] = float(tok[3:])
            elif tok.startswith("seed") and tok[4:].isdigit():
                kw["seed"] = int(tok[4:])
            elif tok == "oracle":
                kw["oracle"] = True
            else:
                raise ValueError("unknown")
        except ValueError as e:
            if strict:
                raise ValueError(f"{'unknown' if str(e) == 'unknown' else 'bad'} variant token {tok!r} in {s!r} "
                                 "(havefun/variants.py: sds<λ>, lap<λ>, seed<N>, oracle)") from None
    v = Variant(**kw)
    if strict and v.name != s:
        raise ValueError(f"variant {s!r} is not canonical: the same run is named {v.name!r}")
    return v


def comparison_variant(shots: int, guided: bool) -> Variant:
    """HaveFun's run in the comparison (and the seed table) at ``shots``: with guidance, the
    paper's λ_sds for that shot count; without, ``base``."""
    return Variant(lambda_sds=default_lambda_sds(int(shots))) if guided else Variant()


# --------------------------------------------------------------------------------- ablation tables
@dataclass(frozen=True)
class Row:
    """A row of an ablation table: its label (the paper's row name where the paper has the row;
    havefun.tables.PAPER keys its figures by it) and the run it stands for."""

    label: str
    variant: Variant


@dataclass(frozen=True)
class Ablation:
    """An ablation table: HaveFun on the first ``ablation_subjects`` of each kind of ``kinds`` at
    ``shots`` (None: the config's ``ablation_shots``), one run per row. Every row is compared with
    the first (paired over subjects)."""

    kinds: tuple
    shots: Optional[int]
    rows: tuple

    @property
    def reference(self) -> Row:
        return self.rows[0]


_V = Variant
#: the ablation tables: paper Table 1 (top: ablation_sds, bottom: ablation_hand), supplement Tables 5
#: (ablation_normal_depth) and 6 (sds_8shot), and ours: simulated against oracle estimator inputs
ABLATIONS = {
    "ablation_sds": Ablation(("body",), 4, (
        Row("sds0", _V()), Row("sds0.01", _V(0.01)), Row("sds0.05", _V(0.05)), Row("sds1", _V(1.0)))),
    # the hand's default λ_lap is 1: the paper's "lap1" rows are the default's runs
    "ablation_hand": Ablation(("hand",), 2, (
        Row("sds0_lap1", _V()), Row("sds0.01_lap1", _V(0.01)), Row("sds0.05_lap1", _V(0.05)), Row("sds1_lap1", _V(1.0)),
        Row("sds0.05_lap0", _V(0.05, lap=0.0)), Row("sds0.05_lap5", _V(0.05, lap=5.0)))),
    # the paper's default (normal + depth on) is the comparison's run: "base"
    "ablation_normal_depth": Ablation(("body",), None, (
        Row("normal_depth", _V()), Row("normal", _V(depth=False)), Row("depth", _V(normal=False)),
        Row("none", _V(normal=False, depth=False)))),
    "sds_8shot": Ablation(("body",), 8, (Row("sds0", _V()), Row("sds0.01", _V(0.01)), Row("sds1", _V(1.0)))),
    # the default (simulated estimator inputs) against the noise-free "oracle inputs"
    "ablation_inputs": Ablation(("body", "hand"), None, (
        Row("estimated inputs (default)", _V()), Row("oracle inputs", _V(oracle=True)))),
}


# ------------------------------------------------------------------------------------- overrides
def shell_quote(overrides: Iterable) -> str:
    """Hydra overrides as words of a shell command line: each in single quotes (a ``'`` inside
    written ``'"'"'``), joined by spaces (the workflow's rules)."""
    return " ".join("'" + str(o).replace("'", "'\"'\"'") + "'" for o in overrides)
