"""The repair stage's options, one frozen dataclass per command, each checking itself on
construction (dettools.errors.check). Light on purpose: no torch, no numpy, so the CLI reads its
defaults from here and a batch worker pickles a config without loading a model.

- RepairConfig: `det repair` (every method in one command; dettools.repair.run).
- TrainConfig: `det train --mode diffusion|regress` (dettools.repair.frames.diffusion.train).
- CsdiTrainConfig: `det train --mode csdi` (dettools.repair.series.csdi.train).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from dettools import registry
from dettools.errors import check
from dettools.runtime import DEVICES, torch_device

# Draws per gap when RepairConfig.samples is None. The frame repair's draws barely differ once
# the warp prior fixes the turn, and the 1-D csdi imputer's do (docs/repair.md, "Speed and the
# defaults", has the measurements).
DEFAULT_SAMPLES = {"diffusion": 1, "regress": 1, "csdi": 8}
DEFAULT_STEPS = 2  # diffusion sampling steps (of the L = 100 of a full chain), chosen on the tuning grid (docs/repair.md, "The sampler's steps")
DECODES = registry.DECODES  # residual = warp + D(z) - D(E(warp)); direct = D(z) alone
FRAME_BANDS = registry.FRAME_BANDS


@dataclass(frozen=True)
class RepairConfig:
    """What `det repair` does to one log.

    methods: every method to run, each once (registry.METHODS); each writes /angle/<method>.
    model: the frame model (diffusion or regress) to use instead of the shipped one; only with
      exactly one frame method. csdi_model: the same for csdi.
    samples: draws per gap, N (None: DEFAULT_SAMPLES of each method; regress always draws one).
    seed: seeds the sampling noise (same seed, same log).
    steps: diffusion sampling steps, a subsequence of the model's L.
    prior: the frame models' condition: 'blend' (the gap's end latents blended, the paper's form)
      or an angle baseline whose fill turns the valid crops into a warp prior; None: what the
      model was trained with.
    strength: where the chain starts, 1 = pure noise, less = the noised prior (SDEdit).
    decode: how filled latents become pixels (DECODES; the first is the default).
    coverage: the calibrated band's nominal coverage (low_deg, high_deg on every anomalous frame;
      repair/bands/calibrate.py).
    stretches: at most this many self-validation stretches per interval (repair/bands/validate.py),
      which calibrate the bands and choose auto's method; 0: none (every band from the shipped
      reference, and said so).
    candidates: the methods `auto` chooses from (each is run and written too).
    evidence: 'auto' (every method also takes what the anomalous frames still show: the
      readings on them, their restorations and partial views, repair/evidence/readings.py; the angle
      methods as observations, the frame methods as the angle they draw and the pixels they
      keep) or 'none' (every method fills the interval from the valid frames around it alone:
      the paper's protocol, kept for its tables).
    device: where the learned models run: 'auto' (CUDA where torch sees it, else the CPU),
      'cpu' or 'cuda' (runtime.torch_device). Not in the log: the CPU's output is the same bytes
      whatever the setting, and the noise is drawn on the CPU on every device.
    frame_bands: how a frame method's stretches are scored: 'prior' (its warp prior's fill of
      each stretch, the band widened by the repaired frames' departure from their prior; a
      model trained on the blend prior has none and is scored as with 'model') or 'model' (the
      model repairs every stretch). docs/bands.md.
    """

    methods: tuple[str, ...] = ("spline",)
    model: str | Path | None = None
    csdi_model: str | Path | None = None
    samples: int | None = None
    seed: int = 0
    steps: int = DEFAULT_STEPS
    prior: str | None = None
    strength: float = 1.0
    decode: str = DECODES[0]
    evidence: str = "auto"
    coverage: float = 0.9
    stretches: int = 6
    candidates: tuple[str, ...] = registry.AUTO_CANDIDATES
    device: str = "auto"
    frame_bands: str = FRAME_BANDS[0]

    def __post_init__(self):
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "candidates", tuple(self.candidates))
        check(len(self.methods) > 0, "method", "at least one method", self.methods)
        _check_device(self.device)
        check(self.frame_bands in FRAME_BANDS, "frame_bands", " or ".join(FRAME_BANDS), self.frame_bands)
        names = (*registry.METHODS, registry.AUTO)
        for m in self.methods:
            check(m in names, "method", f"one of {', '.join(names)}", m)
        check(len(set(self.methods)) == len(self.methods), "method", "each method once", list(self.methods))
        check(len(self.candidates) > 0, "candidates", "at least one method", self.candidates)
        for m in self.candidates:
            check(m in registry.METHODS, "candidates", f"methods among {', '.join(registry.METHODS)}", m)
        check(0.0 < self.coverage < 1.0, "coverage", "in (0, 1)", self.coverage)
        check(0 <= self.stretches <= 100, "stretches", "in [0, 100]", self.stretches)
        if registry.AUTO in self.methods:  # auto runs (and writes) its candidates, then itself
            rest = [m for m in self.methods if m != registry.AUTO]
            object.__setattr__(self, "methods", (*rest, *(c for c in self.candidates if c not in rest), registry.AUTO))
        check(self.model is None or len(self.frame_methods) == 1, "model", "with exactly one learned method (diffusion or regress)", self.model)
        check(self.samples is None or self.samples >= 1, "samples", ">= 1", self.samples)
        check(1 <= self.steps <= 1000, "steps", "in [1, 1000]", self.steps)
        check(self.prior is None or self.prior in registry.PRIORS, "prior", f"'blend' or one of {', '.join(registry.ANGLE_METHODS)}", self.prior)
        check(0.0 < self.strength <= 1.0, "strength", "in (0, 1]", self.strength)
        check(self.decode in DECODES, "decode", " or ".join(DECODES), self.decode)
        check(self.evidence in registry.EVIDENCE, "evidence", " or ".join(registry.EVIDENCE), self.evidence)

    @property
    def frame_methods(self) -> tuple[str, ...]:
        """The methods that repair the frames (one pass over the video each)."""
        return tuple(m for m in self.methods if m in registry.VIDEO_METHODS)

    @property
    def angle_methods(self) -> tuple[str, ...]:
        """The methods that fill the angle series (one pass for all of them)."""
        return tuple(m for m in self.methods if m not in registry.VIDEO_METHODS)

    def draws(self, method: str) -> int:
        """N, the draws per gap of `method`: `samples`, or the method's default."""
        return self.samples or DEFAULT_SAMPLES[method]


@dataclass(frozen=True)
class TrainConfig:
    """What `det train --mode diffusion|regress` does (self-supervised on clean logs).

    Phase 1 trains E, D on single crops for ae_steps (batches of ae_batch); phase 2 the denoiser
    p_theta on clips for steps (batches of batch clips), E frozen; phase 3 (decoder_steps > 0) D
    alone on E's frozen latents. A checkpoint is written every checkpoint_every steps.
    jitter: crop centre jitter, in crop sides (the interpolated centre's error at repair time).
    prior: the denoiser's condition: 'blend', or an angle baseline whose fill of the log's other
      valid yaws gives the warp prior; with a baseline, prior_share of the batches carry a warp
      prior (from a pool of prior_pool windows per gap length, fitted once), the rest the blend.
    minutes: a wall-clock budget for the whole run (None: none); the autoencoder stops at
      ae_share of it, the denoiser at all of it, whichever comes first, the step counts or the clock.
    init: a model whose E and D are reused (phase 1 skipped); keep_denoiser: its denoiser too,
      as the starting point (its design then wins over the model config given to train()).
    device: where it trains, as RepairConfig's; not in the model's header (the noise and the
      timesteps are drawn on the CPU's generator on every device, so a seed draws the same).
    """

    mode: str = "diffusion"
    ae_steps: int = 1500
    steps: int = 1500
    ae_batch: int = 24
    batch: int = 4
    lr: float = 1e-3
    seed: int = 0
    threads: int = 2
    device: str = "auto"
    checkpoint_every: int = 250
    jitter: float = 0.1
    prior: str = "gp"
    prior_pool: int = 96
    prior_share: float = 0.75
    minutes: float | None = None
    ae_share: float = 0.45
    decoder_steps: int = 0
    init: str | Path | None = None
    keep_denoiser: bool = False

    def __post_init__(self):
        check(self.mode in registry.VIDEO_METHODS, "mode", "'diffusion' or 'regress'", self.mode)
        _check_device(self.device)
        check(self.ae_steps >= 0 and self.steps >= 0 and self.decoder_steps >= 0, "ae_steps/steps/decoder_steps", ">= 0", (self.ae_steps, self.steps, self.decoder_steps))
        check(self.ae_batch >= 1 and self.batch >= 1, "ae_batch/batch", ">= 1", (self.ae_batch, self.batch))
        check(self.lr > 0, "lr", "> 0", self.lr)
        check(0 <= self.jitter <= 0.5, "jitter", "in [0, 0.5] crop sides", self.jitter)
        check(self.prior in registry.PRIORS, "prior", f"'blend' or one of {', '.join(registry.ANGLE_METHODS)}", self.prior)
        check(self.minutes is None or self.minutes > 0, "minutes", "> 0 or None", self.minutes)
        check(0 < self.ae_share < 1, "ae_share", "in (0, 1)", self.ae_share)
        check(self.prior_pool >= 1 and 0 <= self.prior_share <= 1, "prior_pool/prior_share", ">= 1 and in [0, 1]", (self.prior_pool, self.prior_share))
        check(self.init is not None or not self.keep_denoiser, "keep_denoiser", "with init (a model to start from)", self.keep_denoiser)


@dataclass(frozen=True)
class CsdiTrainConfig:
    """What `det train --mode csdi` does: steps batches of batch windows cut from clean logs'
    ArUco angles, Adam at lr, seeded by seed, on device (as TrainConfig's)."""

    steps: int = 3000
    batch: int = 64
    lr: float = 1e-3
    seed: int = 0
    device: str = "auto"

    def __post_init__(self):
        check(self.steps >= 0, "steps", ">= 0", self.steps)
        _check_device(self.device)
        check(self.batch >= 1, "batch", ">= 1", self.batch)
        check(self.lr > 0, "lr", "> 0", self.lr)


def _check_device(device: str) -> None:
    """A device setting (runtime.DEVICES); 'cuda' refused at once where torch sees no GPU."""
    check(device in DEVICES, "device", " or ".join(DEVICES), device)
    if device == "cuda":  # refused before any log is read
        torch_device(device)
