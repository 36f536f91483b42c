"""Configuration: plain dataclasses, named presets, command-line overrides, JSON round trip.

Two presets:

``paper``
    The RAVEN paper's setting for a GPU (appendix C): ResNet-18 (GroupNorm, no max-pool), 84 -> 76
    crop (5 x 5 cells per camera), 64 scalar + 64 vector + 64 point channels, 8 heads, 2 encoder
    blocks, 4 decoder blocks, 2 observation steps, 16 action steps (8 executed), flow matching with
    10 exponential steps (scale 4), time-embedding scale 20, loss weights 10 / 10 / 1; batch 64,
    AdamW (lr 1e-4, betas (0.95, 0.999), weight decay 1e-6), cosine schedule with 500 warm-up
    steps, EMA (power 0.75, max 0.9999), as in Diffusion Policy.
``cpu-small``
    Same architecture, scaled to learn within minutes on a 2-core CPU: a narrow one-block-per-stage
    ResNet with its stage strides at the front (2, 2, 2, 1), 16s+16v+16p channels, 4 heads, 1 encoder
    and 1 decoder block, one observation step, four flow-matching (noise, time) draws per
    observation, frames cached in memory, batch 32, lr 2e-3 with 50 warm-up steps, EMA capped at
    0.999. Chosen by measured learning curves on 30 Lift demonstrations (docs/raven/learning_speed.rst).

Overrides: ``--section.field value`` or ``section.field=value`` (``--train.lr 3e-4``,
``model.num_heads=4``, ``--model.backbone_widths 32,64,128,128``, ``--train.ema false``).
"""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Sequence

if TYPE_CHECKING:
    from geotok.nn import BlockConfig

__all__ = [
    "ModelConfig",
    "FlowConfig",
    "DataConfig",
    "TrainConfig",
    "Config",
    "PRESETS",
    "preset",
    "apply_overrides",
    "parse_overrides",
]


@dataclass
class ModelConfig:
    """Network architecture. The ``cameras``/``robots`` fields describe the data and are filled
    from the dataset by ``train.py``."""

    backbone_widths: tuple[int, ...] = (64, 128, 256, 512)  # ResNet stage widths (ResNet-18: 64,128,256,512)
    backbone_blocks: tuple[int, ...] = (2, 2, 2, 2)  # residual blocks per ResNet stage
    backbone_strides: tuple[int, ...] = (1, 2, 2, 2)  # stride of each ResNet stage (16 in all with the stem); (2, 2, 2, 1): ~2x cheaper on a CPU
    pretrained_backbone: str | None = None  # path to torchvision-format weights, or "torchvision"
    feature_type: str = "64s+64v+64p"  # RAVEN: token features (scalars s, vectors v, points p per token)
    num_heads: int = 8  # RAVEN: attention heads
    encoder_blocks: int = 2  # RAVEN: GTA transformer blocks over the scene tokens
    decoder_blocks: int = 4  # RAVEN: action decoder blocks
    ffn_multiplier: int = 4  # feed-forward hidden width = ffn_multiplier * feature dim
    dropout: float = 0.0  # dropout in the transformer blocks
    n_obs_steps: int = 2  # observation steps in the history (To: t-1, t)
    horizon: int = 16  # predicted action steps per chunk (Ta)
    n_action_steps: int = 8  # of the predicted steps, executed before predicting again (the re-planning period)
    chunk_blending: str = "none"  # closed loop: none (execute each chunk's steps) | ensemble (ACT's temporal ensembling of every chunk covering a step) | crossfade (raven.blending)
    ensemble_decay: float = 0.01  # chunk_blending=ensemble: ACT's k in the weights exp(-k i), i = 0 the oldest chunk
    crop_size: int = 76  # square crop of every frame (random at training, centre at evaluation); intrinsics follow
    time_embedding_dim: int = 64  # RAVEN: width of the flow-time embedding
    time_embedding_scale: float = 20.0  # RAVEN: flow time scaled by this before its sinusoidal embedding
    decoder_self_attention: str = "block-causal"  # RAVEN: action tokens' mask: block-causal (all arms of a step see each other) | causal | full
    cameras: tuple[str, ...] = ()  # data description, filled from the dataset: camera names
    camera_models: tuple[str, ...] = ()  # data description: camera model per camera (pinhole | fisheye)
    robots: tuple[str, ...] = ()  # data description: arm names
    gripper_dims: tuple[int, ...] = ()  # data description: gripper state size per arm

    def block_config(self) -> BlockConfig:
        """The :class:`geotok.nn.BlockConfig` of every encoder and decoder block: ``num_heads`` heads,
        feed-forward width ``ffn_multiplier * feature dim``, ``dropout``, the library's other defaults."""
        from geotok import FeatureType
        from geotok.nn import AttentionConfig, BlockConfig, FeedForwardConfig

        hidden = self.ffn_multiplier * FeatureType.parse(self.feature_type).dim
        return BlockConfig(AttentionConfig(self.num_heads), FeedForwardConfig(hidden), dropout=self.dropout)


@dataclass
class FlowConfig:
    """Flow matching (appendix C / PointFlowMatch)."""

    num_steps: int = 10  # integration steps at inference
    schedule: str = "exp"  # integration step schedule: exp | uniform
    exp_scale: float = 4.0  # scale of the exponential step schedule
    noise_scale: float = 1.0  # standard deviation of the initial noise
    sample_noise_scale: float | None = None  # RAVEN: start-noise std at inference (None: noise_scale; 0: start from x0 = 0)
    translation_weight: float = 10.0  # loss weight of the translation part
    rotation_weight: float = 10.0  # loss weight of the 6D rotation part
    gripper_weight: float = 1.0  # loss weight of the gripper part
    mask_padded_actions: bool = False  # Diffusion Policy trains on the repeated border actions too
    samples_per_observation: int = 1  # RAVEN: (noise, time) draws per observation in training; the encoder runs once for all


@dataclass
class DataConfig:
    """Where the demonstrations are and how they are sampled."""

    dataset: str = ""  # dataset directory (RAVEN episode format); train.py's --dataset
    val_fraction: float = 0.1  # fraction of the episodes held out for validation
    num_workers: int = 0  # DataLoader worker processes
    max_episodes: int = 0  # 0 = all
    resize: int = 0  # > 0: resize frames to resize x resize before cropping (intrinsics follow)
    stats_samples: int = 4096  # samples used to estimate the normalization statistics
    cache_frames: bool = False  # keep the frames in memory once read (a small dataset: most of the loading time saved)


@dataclass
class TrainConfig:
    """Optimisation, EMA, logging and checkpoints."""

    steps: int = 50_000  # optimisation steps
    max_minutes: float = 0.0  # > 0: a training-time budget; the run stops when it is spent (or at steps) and the cosine decay follows it
    batch_size: int = 64  # global batch size (split over DDP ranks)
    lr: float = 1e-4  # AdamW learning rate (peak, after the warm-up)
    betas: tuple[float, ...] = (0.95, 0.999)  # AdamW betas
    weight_decay: float = 1e-6  # AdamW weight decay
    warmup_steps: int = 500  # linear warm-up steps before the cosine decay
    grad_clip: float = 0.0  # 0 = off
    ema: bool = True  # keep an exponential moving average of the weights (deployed when on)
    ema_power: float = 0.75  # EMA power schedule exponent
    ema_max_decay: float = 0.9999  # EMA decay cap
    ema_decay: float = 0.0  # > 0: a fixed decay instead of the power schedule
    log_every: int = 50  # steps between metrics.csv rows
    val_every: int = 1000  # steps between validations
    val_batches: int = 8  # validation batches per validation
    checkpoint_every: int = 5000  # steps between checkpoints
    keep_checkpoints: int = 3  # newest checkpoints kept (0 = all)
    seed: int = 0  # seed of the run (data order, initialisation, augmentation)
    device: str = "auto"  # auto | cpu | cuda | cuda:N
    run_name: str = ""  # run directory name under runs_dir (default: [policy-]preset-dataset)
    runs_dir: str = "runs"  # where run directories go
    resume: bool = True  # resume from the newest checkpoint of the run directory
    progress: bool = True  # show a progress bar
    threads: int = 0  # torch.set_num_threads on CPU; 0 = leave as is


@dataclass
class DiffPoConfig:
    """The Diffusion Policy baseline (``policy = "diffpo"``, :mod:`raven.baseline.diffpo`): its image-policy defaults."""

    down_dims: tuple[int, ...] = (512, 1024, 2048)  # U-Net channel widths per level
    kernel_size: int = 5  # U-Net temporal convolution kernel
    n_groups: int = 8  # U-Net GroupNorm groups
    diffusion_step_embed_dim: int = 128  # width of the diffusion-step embedding
    cond_predict_scale: bool = True  # FiLM predicts a scale and a bias (else a bias only)
    num_train_timesteps: int = 100  # DDPM training timesteps
    num_inference_steps: int = 100  # DDPM denoising steps at inference
    beta_schedule: str = "squaredcos_cap_v2"  # DDPM noise schedule (diffusers name)
    prediction_type: str = "epsilon"  # what the U-Net predicts: epsilon | sample
    share_backbone: bool = False  # Diffusion Policy: one ResNet per camera


@dataclass
class Config:
    """Everything a training run needs (saved next to every checkpoint as ``config.json``)."""

    preset: str = "paper"
    policy: str = "raven"  # "raven" or "diffpo" (the Diffusion Policy baseline, raven.baseline.diffpo)
    model: ModelConfig = field(default_factory=ModelConfig)
    flow: FlowConfig = field(default_factory=FlowConfig)
    data: DataConfig = field(default_factory=DataConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    diffpo: DiffPoConfig = field(default_factory=DiffPoConfig)  # used when policy == "diffpo"

    def __post_init__(self) -> None:
        # the sections of the policies registered in raven.policies other than the fields above, by name
        # (only those used are created and saved: a bc config has a "bc" section, a raven config none)
        self.__dict__.setdefault("_policy_sections", {})

    def __getattr__(self, name: str) -> Any:
        # called only for names that are not fields: a registered policy's section, created on first use
        if name.startswith("_"):
            raise AttributeError(name)
        sections = self.__dict__.setdefault("_policy_sections", {})
        if name not in sections:
            section_cls = _policy_section_cls(name)
            if section_cls is None:
                raise AttributeError(f"{type(self).__name__} has no section or attribute {name!r}")
            sections[name] = section_cls()
        return sections[name]

    def section(self, name: str) -> Any:
        """The section ``name``: a field above or a registered policy's own section."""
        return getattr(self, name)

    def section_names(self) -> tuple[str, ...]:
        """The sections this config holds: the fields above, then the policy sections in use."""
        fixed = tuple(f.name for f in dataclasses.fields(self) if f.name not in ("preset", "policy"))
        return fixed + tuple(n for n in self.__dict__.get("_policy_sections", {}) if n not in fixed)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-compatible dictionary (the fields above, plus the policy sections in use)."""
        data = dataclasses.asdict(self)
        spec_section = _policy_section_name(self.policy)
        if spec_section is not None and spec_section not in data:
            getattr(self, spec_section)  # the active policy's section is always saved
        for name, section in self.__dict__.get("_policy_sections", {}).items():
            data[name] = dataclasses.asdict(section)
        return data

    def to_json(self, indent: int = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "Config":
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError``. A dict without ``policy`` (written
        before there was a choice) is RAVEN's."""
        if not isinstance(data, dict):
            raise TypeError(f"data: expected a dict, got {type(data).__name__}")
        kwargs: dict[str, Any] = {}
        for f in dataclasses.fields(cls):
            if f.name not in data:
                continue
            value = data[f.name]
            if f.name in ("preset", "policy"):
                kwargs[f.name] = str(value)
            else:
                kwargs[f.name] = _section_from_dict(_SECTIONS[f.name], value, f.name)
        extra = {}
        for name in set(data) - {f.name for f in dataclasses.fields(cls)}:
            section_cls = _policy_section_cls(name)
            if section_cls is None:
                raise ValueError(f"data: unknown config section {name!r}")
            extra[name] = _section_from_dict(section_cls, data[name], name)
        cfg = cls(**kwargs)
        cfg.__dict__["_policy_sections"].update(extra)
        return cfg

    @classmethod
    def from_json(cls, text: str) -> "Config":
        return cls.from_dict(json.loads(text))


_SECTIONS = {"model": ModelConfig, "flow": FlowConfig, "data": DataConfig, "train": TrainConfig, "diffpo": DiffPoConfig}


def _policy_section_cls(name: str) -> type | None:
    """The dataclass of a registered policy's own section called ``name`` (not one of the fields of Config)."""
    if name in _SECTIONS:
        return None
    from raven.policies.registry import section_owner

    spec = section_owner(name)
    return spec.config_cls if spec is not None else None


def _policy_section_name(policy: str) -> str | None:
    from raven.policies.registry import get_policy

    try:
        return get_policy(policy).section
    except ValueError:
        return None


def _section_from_dict(section_cls: type, data: dict[str, Any], name: str) -> Any:
    if not isinstance(data, dict):
        raise TypeError(f"{name}: expected a dict, got {type(data).__name__}")
    hints = typing.get_type_hints(section_cls)
    names = {f.name for f in dataclasses.fields(section_cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"{name}: unknown fields {sorted(unknown)} (known: {sorted(names)})")
    return section_cls(**{k: _coerce(hints[k], v, f"{name}.{k}") for k, v in data.items()})


def _coerce(tp: Any, value: Any, name: str) -> Any:
    """Convert ``value`` (a JSON value or a command-line string) to the annotated type ``tp``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Union or origin is types.UnionType:
        if value is None or (isinstance(value, str) and value.lower() in ("none", "null", "")):
            if type(None) in args:
                return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(inner[0], value, name)
    if origin in (tuple, list) or tp in (tuple, list):
        item = args[0] if args else str
        if isinstance(value, str):
            text = value.strip().strip("()[]")
            parts = [p.strip() for p in text.split(",") if p.strip()]
        elif isinstance(value, (list, tuple)):
            parts = list(value)
        else:
            raise ValueError(f"{name}: expected a comma-separated list, got {value!r}")
        return tuple(_coerce(item, p, name) for p in parts)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("1", "true", "yes", "on"):
            return True
        if isinstance(value, str) and value.lower() in ("0", "false", "no", "off"):
            return False
        raise ValueError(f"{name}: expected true/false, got {value!r}")
    if tp is int:
        try:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(float(value)) if isinstance(value, str) and "e" in value.lower() else int(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected an integer, got {value!r}") from None
    if tp is float:
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{name}: expected a number, got {value!r}") from None
    if tp is str:
        return str(value)
    return value


def _paper() -> Config:
    return Config(preset="paper")


def _cpu_small() -> Config:
    cfg = Config(preset="cpu-small")
    cfg.model.backbone_widths = (16, 32, 64, 64)
    cfg.model.backbone_blocks = (1, 1, 1, 1)
    cfg.model.backbone_strides = (2, 2, 2, 1)  # the first stage at 19 x 19: half the backbone's time, as good on Lift
    cfg.model.feature_type = "16s+16v+16p"
    cfg.model.num_heads = 4
    cfg.model.encoder_blocks = 1
    cfg.model.decoder_blocks = 1  # ten decoder passes per chunk dominate CPU inference
    cfg.model.time_embedding_dim = 32
    cfg.model.ffn_multiplier = 2
    cfg.model.n_obs_steps = 1  # half the images of two steps; on Lift as good (docs/raven/learning_speed.rst)
    cfg.flow.samples_per_observation = 4  # four (noise, time) draws per encoding: the decoder learns ~2x faster
    cfg.data.cache_frames = True
    cfg.train.batch_size = 32
    cfg.train.lr = 2e-3  # learns faster than 1e-3 over the first 1000 steps (docs/raven/learning_speed.rst)
    cfg.train.warmup_steps = 50
    cfg.train.steps = 2000
    cfg.train.log_every = 20
    cfg.train.val_every = 200
    cfg.train.val_batches = 4
    cfg.train.checkpoint_every = 500
    cfg.train.ema_max_decay = 0.999
    cfg.data.stats_samples = 1024
    # the baseline at a CPU size: a narrower U-Net and 20 of the 100 DDPM steps at inference
    cfg.diffpo.down_dims = (64, 128, 256)
    cfg.diffpo.diffusion_step_embed_dim = 64
    cfg.diffpo.num_inference_steps = 20
    return cfg


PRESETS = {"paper": _paper, "cpu-small": _cpu_small}


def preset(name: str, policy: str | None = None) -> Config:
    """A fresh :class:`Config` of the named preset (``"paper"`` or ``"cpu-small"``).

    With ``policy`` (a name registered in :mod:`raven.policies`), ``config.policy`` is set and that policy's
    own adjustment of the preset is applied (its training budget, the sizes of its section).
    """
    if name not in PRESETS:
        raise ValueError(f"name: unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    cfg = PRESETS[name]()
    if policy is not None:
        from raven.policies.registry import get_policy

        spec = get_policy(policy)
        cfg.policy = spec.name
        adjust = spec.presets.get(name)
        if adjust is not None:
            adjust(cfg)
    return cfg


def parse_overrides(args: Sequence[str]) -> list[tuple[str, str]]:
    """``["--train.lr", "3e-4", "model.num_heads=4"]`` -> ``[("train.lr", "3e-4"), ("model.num_heads", "4")]``."""
    out: list[tuple[str, str]] = []
    args = list(args)
    i = 0
    while i < len(args):
        arg = args[i]
        key = arg[2:] if arg.startswith("--") else arg
        if "=" in key:
            k, v = key.split("=", 1)
            out.append((k, v))
            i += 1
        elif arg.startswith("--"):
            # one value, or several (a list the way --help spells it: --model.backbone_widths 16 32 64 64)
            values = []
            while i + 1 + len(values) < len(args):
                nxt = args[i + 1 + len(values)]
                if (nxt.startswith("--") and not _is_number(nxt)) or "=" in nxt or (values and "." in nxt and not _is_number(nxt)):
                    break
                values.append(nxt)
            if not values:
                raise ValueError(f"args: override {arg!r} has no value")
            out.append((key, values[0] if len(values) == 1 else ",".join(values)))
            i += 1 + len(values)
        else:
            raise ValueError(f"args: expected '--section.field value' or 'section.field=value', got {arg!r}")
    return out


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def apply_overrides(cfg: Config, overrides: Sequence[str] | Sequence[tuple[str, str]]) -> Config:
    """Apply overrides in place (and return ``cfg``). Unknown keys raise ``ValueError``."""
    pairs = [o for o in overrides if isinstance(o, tuple)]
    if len(pairs) != len(overrides):
        pairs = parse_overrides([o for o in overrides])  # type: ignore[misc]
    for key, value in pairs:
        key = key.replace("-", "_")
        section_name, _, field_name = key.partition(".")
        if (section_name not in _SECTIONS and _policy_section_cls(section_name) is None) or not field_name:
            known = sorted({*_SECTIONS, *cfg.section_names()})
            if _policy_section_name(cfg.policy):
                known = sorted({*known, _policy_section_name(cfg.policy)})
            raise ValueError(f"overrides: unknown key {key!r}; expected section.field with section in {known}")
        section = getattr(cfg, section_name)
        hints = typing.get_type_hints(type(section))
        if field_name not in hints:
            known = sorted(f.name for f in dataclasses.fields(section))
            raise ValueError(f"overrides: unknown field {key!r}; {section_name} has {known}")
        setattr(section, field_name, _coerce(hints[field_name], value, key))
    return cfg
