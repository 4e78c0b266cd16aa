"""The study's filters: the nominal and the gPC H-infinity syntheses (offline_synth.synth),
fresh or re-derived from given gain files.

A gain file holds only the discrete observer; the analyses need the continuous gain K and the
uncertain design, so a given file is re-synthesized from its embedded synth_config and checked
to be the same gain (`from_gain_file`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from study.config import StudyConfig, synth_config
from study.errors import GainFileError
from study.timer import Timer

if TYPE_CHECKING:
    from offline_synth.airframe import Airframe
    from offline_synth.linearize import Linearization
    from offline_synth.synth import SynthOutcome


@dataclass(frozen=True)
class Syntheses:
    """The nominal filter and the gPC filter under each formulation (`main`: cfg.formulation,
    the filter of the figures and the truth check; its design is the uncertain model)."""

    nominal: SynthOutcome
    gpc: dict[str, SynthOutcome]
    main: SynthOutcome


def from_gain_file(af: Airframe, lin: Linearization, path: str) -> SynthOutcome:
    """Re-derive a gain file's synthesis from its embedded configuration (the file holds only
    the discrete observer; the analysis needs the continuous K) and check it is the same gain."""
    from offline_synth.augment import AugmentConfig
    from offline_synth.synth import SynthConfig, synthesize_gain
    from onboard.errors import OnboardError
    from onboard.gain_file import read_gain_file

    try:
        g = read_gain_file(path)
    except OnboardError as exc:
        raise GainFileError(str(exc)) from None
    d = dict(g.extra.get("synth_config") or {})
    if not d:
        raise GainFileError(f"{path}: gain file has no synth_config (not made by offline_synth synth)")
    aug = d.pop("augment", {})
    d["entries"] = tuple(tuple(e) for e in d.get("entries", ()))
    d["params"] = tuple(d.get("params", ()))
    aug_kw: dict[str, Any] = dict(aug)
    aug_kw["state_output_weights"] = {
        int(k): float(v) for k, v in aug.get("state_output_weights", {}).items()
    }
    try:
        cfg = SynthConfig(**d, augment=AugmentConfig(**aug_kw))
    except TypeError as exc:
        raise GainFileError(f"{path}: unreadable synth_config ({exc})") from None
    out = synthesize_gain(af, cfg, lin)
    if out.gain.Phi.shape != g.Phi.shape or not np.allclose(out.gain.Phi, g.Phi, rtol=1e-6, atol=1e-9):
        raise GainFileError(
            f"{path}: re-synthesis from its synth_config gives a different gain (made by another version?)"
        )
    return out


def synthesize_filters(cfg: StudyConfig, af: Airframe, lin: Linearization, tm: Timer) -> Syntheses:
    """Step 1 of the study: the nominal synthesis, then the gPC one under cfg.formulation and
    every formulation of Table 4 (only cfg.formulation with the structured solver: it is
    blockwise only, and Table 4 under exact / eps needs the dense route)."""
    from offline_synth.synth import synthesize_gain

    if cfg.gain_nominal:
        nom = tm.run("synthesis_nominal", lambda: from_gain_file(af, lin, cfg.gain_nominal or ""))
    else:
        nom = tm.run(
            "synthesis_nominal", lambda: synthesize_gain(af, synth_config(cfg, "blockwise", True), lin)
        )
    gpcs: dict[str, SynthOutcome] = {}
    forms = (cfg.formulation,) if cfg.solver == "structured" else (cfg.formulation, *cfg.formulations)
    for form in dict.fromkeys(forms):
        if cfg.gain_gpc and form == cfg.formulation:
            gpcs[form] = tm.run("synthesis_gpc", lambda: from_gain_file(af, lin, cfg.gain_gpc or ""))
        else:
            sc = synth_config(cfg, form)
            gpcs[form] = tm.run("synthesis_gpc", functools.partial(synthesize_gain, af, sc, lin))
    return Syntheses(nom, gpcs, gpcs[cfg.formulation])
