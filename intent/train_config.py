"""The settings of ``python -m intent.train``: ``TrainConfig``, one group per part of a run (the
model, the data, the augmentation, the optimisation, the output folder), one setting per flag
(``sim.config_groups``: flat flags and recorded settings, grouped fields). A field's ``help`` is
its flag's; ``required`` and ``choices`` are the flag's too."""

from __future__ import annotations

from dataclasses import dataclass, field

from sim.config_groups import SETTING


@dataclass
class ModelConfig:
    """The IEN to train: its input and where its weights start."""

    modality: str = field(default="depth", metadata={
        "required": True, "choices": ("depth", "rgb", "rgb-hand"), "help": "depth | rgb | rgb-hand"})
    scene: str = field(default="ao", metadata={
        "required": True, "choices": ("ao", "o"), "help": "ao (affordances + boxes) | o (boxes)"})
    max_depth_mm: float = field(default=650.0, metadata={
        "help": "depth modality: farther is background (IENConfig.max_depth_mm)"})
    depth_near_mm: float = field(default=250.0, metadata={
        "help": "depth modality: nearness 1 at this depth (IENConfig.depth_near_mm)"})
    init_from: str = field(default="", metadata={
        "help": "start from this IEN model folder's weights instead of a fresh init "
                "(same modality and scene), e.g. to fine-tune a shipped checkpoint"})


@dataclass
class DataConfig:
    """The trials, the validation split and the windows cut from them."""

    folder: str = field(default="", metadata={
        SETTING: "data", "required": True, "help": "folder of training trial files"})
    val_fraction: float = field(default=0.1, metadata={"help": "trials held out for validation"})
    hand_mask_source: str = field(default="extractor", metadata={
        "help": "rgb-hand masks: extractor (sim.hand_extraction, honest) | recorded"})
    target_sigma_px: float = field(default=5.0, metadata={
        "help": "std of the target Gaussian on the cup, robot pixels"})
    window_frames: int = field(default=10, metadata={"help": "frames per window (paper: 10)"})
    early_fraction: float = field(default=0.5, metadata={
        "help": "share of each batch drawn from early windows (the test feeds frames "
                "1..15 from the trial start)"})
    early_max_start: int = field(default=3, metadata={
        "help": "a window is 'early' if it starts before this frame (recordings start at "
                "movement onset, so frames 0-2 are where the test's sequences start)"})


@dataclass
class AugmentConfig:
    """What varies a training window so that the model does not learn one user, scene or layout."""

    mix_prob: float = field(default=0.9, metadata={
        "help": "chance a window's non-target cups are swapped for other trials' cups "
                "(stops layout memorisation)"})
    shift_px: int = field(default=3, metadata={
        "help": "random translation of each training window's hand frames, pixels "
                "(the same for all its frames)"})
    time_stretch: float = field(default=0.0, metadata={
        "help": "play each training window at a random speed, rate in [1/(1+x), 1+x] "
                "(users reach at different speeds)"})
    zoom: float = field(default=0.0, metadata={
        "help": "scale each training window's hand frames about the centre by a factor in "
                "[1/(1+x), 1+x] (hand sizes and reach distances differ between people)"})
    learned_scene_prob: float = field(default=0.0, metadata={
        "help": "share of training windows whose scene (masks + boxes) is the AffordanceNet's "
                "prediction on the trial's robot view instead of the ground truth (run time "
                "sees the network's output; predicted once per trial)"})
    box_jitter_px: int = field(default=0, metadata={
        "help": "move each edge of each cup box in a training window's scene input by up to "
                "this many pixels (the AffordanceNet's boxes are a pixel off on some edges; "
                "the target stays on the true cup)"})
    label_noise: float = field(default=0.0, metadata={
        "help": "chance that a pixel on an affordance-label boundary of a training window's "
                "scene takes a neighbour's label (the AffordanceNet's outlines are a pixel "
                "off here and there)"})
    affordance_checkpoint: str = field(default="checkpoints/affordance", metadata={
        "help": "AffordanceNet folder for --learned-scene-prob"})


@dataclass
class OptimConfig:
    """The optimisation: AdamW, warm-up + cosine, the steps and what each supervises."""

    epochs: int = field(default=6, metadata={"help": "passes over all training windows"})
    batch_size: int = field(default=32, metadata={
        "help": "global windows per step (split over torchrun ranks)"})
    lr: float = field(default=3e-3, metadata={"help": "peak AdamW learning rate"})
    weight_decay: float = field(default=1e-4, metadata={"help": "AdamW weight decay"})
    warmup_steps: int = field(default=50, metadata={"help": "linear warm-up steps"})
    min_lr_ratio: float = field(default=0.05, metadata={"help": "cosine floor / peak"})
    grad_clip: float = field(default=1.0, metadata={"help": "global grad-norm clip"})
    decode_steps: int = field(default=3, metadata={
        "help": "steps of each window whose heatmap is supervised (random, saves compute)"})
    max_steps: int = field(default=0, metadata={"help": "stop after this many steps (0: all)"})


@dataclass
class OutputConfig:
    """The run's folder: checkpoints, the best model, the log."""

    folder: str = field(default="", metadata={
        SETTING: "out", "required": True, "help": "output folder (checkpoints/, best/, log)"})
    resume: bool = field(default=False, metadata={"help": "continue from the latest checkpoint"})
    log_every: int = field(default=25, metadata={"help": "steps per log line"})
    checkpoint_every: int = field(default=200, metadata={"help": "steps per checkpoint"})
    keep_checkpoints: int = field(default=3, metadata={"help": "step folders kept on disk"})


@dataclass
class TrainConfig:
    """Settings of ``python -m intent.train``, grouped by part (one setting per flag; ``sim.config_groups``)."""

    seed: int = field(default=0, metadata={"help": "seeds init, split, shuffling, step picks"})
    threads: int = field(default=1, metadata={"help": "torch threads per process"})
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataConfig = field(default_factory=DataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    output: OutputConfig = field(default_factory=OutputConfig)
