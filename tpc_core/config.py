"""Configuration: frozen dataclasses, the named methods, and the presets (`paper`, `cpu`, `debug`).

Every field carries its help text in ``metadata["help"]``; :mod:`tpc_core.cli_config` turns the tree into
command-line flags (``--model.depth 16``, ``--objective.scales.reward 1000``) and back.

Shapes that come from the environment (action size) are constructor arguments of the networks and are never
written back into the config.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Any

from .precision import PRECISIONS
from .precision import validate as validate_precision


def _f(default: Any, help: str, **kw: Any) -> Any:
    """A dataclass field with a help string (a dict default becomes a factory)."""
    if isinstance(default, dict):
        return field(default_factory=lambda: dict(default), metadata={"help": help, **kw})
    return field(default=default, metadata={"help": help, **kw})


@dataclass(frozen=True)
class EnvConfig:
    """Which environment the agent lives in (see :func:`tpc_core.envs.make_env`)."""

    task: str = _f("cartpole_swingup", "DMC task, e.g. cartpole_swingup, cheetah_run, walker_run.")
    background: str = _f("none", "Background setting: none | video | random | motion.")
    image_size: int = _f(64, "Rendered frame height and width in pixels.")
    action_repeat: int = _f(2, "Physics steps per agent action (rewards are summed).")
    episode_steps: int = _f(1000, "Environment (physics) steps per episode.")
    video_dir: str | None = _f(None, "Folder (or one file) of user videos for the `video` and `random` "
                               "backgrounds (default: the bundled clips named by `clips`).")
    clips: str = _f("legacy", "Bundled clips of the `video` and `random` backgrounds: natural (80 clips, "
                    "source-disjoint splits; every preset) | legacy (the 15 clips that runs made before this "
                    "field trained on).")
    mask_mode: str = _f("segmentation", "Background mask: segmentation (exact) | color_key (published code).")
    jump_p: float = _f(0.5, "The `dial` background's predictability knob: the probability per step that its clip "
                            "jumps to a random frame of a random clip (0: a smooth video; 1: as `random`).")
    obs: str = _f("pixels", "Not in the paper, a diagnosis: pixels (the rendered frames) | state (the task's own "
                            "state vector, dm_control's observation, read by MLPs: the same behaviour learner "
                            "on the true state; world-model methods, standard background only).")


@dataclass(frozen=True)
class ModelConfig:
    """World model and behaviour networks (docs/MODEL.md, "The TPC model")."""

    code_dim: int = _f(30, "Size of the latent code s_t (TPC: deterministic E(o_t); Dreamer: stochastic state).")
    deter_dim: int = _f(200, "GRU units of the RSSM (deterministic state h_t).")
    hidden: int = _f(200, "Units of the RSSM's input/prior/posterior MLPs and of the encoder's code MLP.")
    depth: int = _f(32, "Conv depth: channels of the first conv layer (then x2, x4, x8).")
    units: int = _f(400, "Units of the reward, value and actor MLPs.")
    reward_layers: int = _f(2, "Hidden layers of the reward head.")
    value_layers: int = _f(3, "Hidden layers of the value head.")
    actor_layers: int = _f(4, "Hidden layers of the actor.")
    min_std: float = _f(0.0, "Added to softplus(std) of the prior (authors' TPC: 0; Dreamer: 0.1).")
    actor_init_std: float = _f(5.0, "Actor's initial pre-tanh std (Dreamer: 5).")
    actor_mean_scale: float = _f(5.0, "Actor mean = scale * tanh(x / scale) (Dreamer: 5).")
    actor_dist: str = _f("tanh_normal", "Actor distribution: tanh_normal (Dreamer's tanh-squashed Normal, the "
                                        "paper's) | trunc_normal (DreamerV2's: a Normal truncated to [-1, 1], "
                                        "mean tanh(x), std 2 sigmoid(x / 2) + 0.1).")
    init: str = _f("glorot", "Weight init: glorot (Keras default, as the authors' TF code) | torch (PyTorch default).")
    norm_act: str = _f("elu", "Hidden layers of every MLP (RSSM, code, heads, actor): elu (Dreamer, the paper) | "
                              "ln_silu (DreamerV3: Linear, LayerNorm, SiLU).")
    gru: str = _f("gru", "The RSSM's recurrent cell: gru (the paper's) | ln_gru (DreamerV2: LayerNorm over the "
                         "gates, update bias -1).")
    reward_head: str = _f("gaussian", "Reward head: gaussian (paper eq. 6: log N(r; mean, 1)) | twohot (DreamerV3: "
                                      "symlog two-hot over 255 bins; the reward term is its log-likelihood, which "
                                      "objective.scales.reward still weighs).")
    value_head: str = _f("mse", "Value head: mse (paper eq. 9) | twohot (DreamerV3: symlog two-hot, cross-entropy "
                                "to the two-hot lambda-return).")


@dataclass(frozen=True)
class ObjectiveConfig:
    """The representation objective: which terms, their coefficients, and the ablation flags.

    ``scales`` names every term the objective returns; the agent asserts that the key sets match.
    """

    name: str = _f("tpc", "Objective family: tpc | dreamer | cvrl (ablations are flags and scales).")
    scales: dict[str, float] = _f(
        {"tpc": 1.0, "consistency": 0.1, "spc": 1.0, "reward": 1.0},
        "Coefficient of each term (paper: lambda1..lambda4 = tpc, consistency, spc, reward).",
    )
    posterior: str = _f("deterministic", "deterministic (TPC: s_t = E(o_t)) | stochastic (Dreamer: q(s|h,e)).")
    smoothing: bool = _f(True, "Dynamics smoothing: feed s_t + N(0, sg(sigma_t^2)) to the GRU and heads.")
    reward_grad_to_encoder: bool = _f(True, "False: the reward head learns on detached codes (separate reward).")
    target_noise: float = _f(0.2, "Std of the fixed noise added to target codes in the InfoNCE terms.")
    spc_std: float = _f(0.2, "Std of the fixed-variance Gaussian critic of static predictive coding.")
    negatives: str = _f("step", "InfoNCE candidates of the tpc and spc terms: step (paper eq. 4: the other "
                                "sequences at the same step, K = B) | batch (not in the paper: every sequence "
                                "and step of the batch, K = B*T).")
    warmup: int = _f(5, "Leading time steps of each sequence left out of the temporal terms (authors' code: "
                        "warm_up = 5; the paper's sums run from t = 2, i.e. 1).")
    free_nats: float = _f(3.0, "Free nats of the KL term (dreamer, cvrl).")
    kl_balance: float = _f(0.0, "Not in the paper: alpha of DreamerV2's KL balancing, alpha KL(sg(q) || p) + "
                                "(1 - alpha) KL(q || sg(p)) (theirs 0.8; 0: the plain KL) (dreamer, cvrl).")
    center_norm: float = _f(0.0, "Authors' code only: coefficient of -||mean s||^2 (their value 0.01).")
    anneal_consistency: bool = _f(False, "Authors' code only: anneal lambda2 from 0.05 to its scale.")


@dataclass(frozen=True)
class BehaviorConfig:
    """Behaviour learning in imagination (paper section 4)."""

    horizon: int = _f(15, "Imagination horizon H.")
    gamma: float = _f(0.99, "Discount.")
    lam: float = _f(0.95, "Lambda of the lambda-return.")
    target_every: int = _f(100, "Copy the value network to its target every N updates (0: no target net).")
    start_states: int = _f(0, "Posterior states imagination starts from (0: all B*T of the batch).")
    discount_weight: bool = _f(False, "Dreamer code: weight actor/value losses by the cumulative discount.")
    expl_noise: float = _f(0.3, "Std of the Gaussian action noise while collecting.")
    collect: str = _f("mode", "Collecting action: mode (paper) | sample (authors' and Dreamer's code) + noise.")
    mode: str = _f("tanh", "What the executed mode action is (paper: 'the predicted mode action'): tanh (tanh "
                           "of the pre-squash mean: deterministic and cheap, the median of the squashed Normal, "
                           "not its mode) | samples (the authors' and Dreamer's code: the likeliest of 100 "
                           "samples, an approximation of the mode).")
    act_smoothing: bool = _f(False, "Authors' code: the dynamics-smoothing noise (sec. 3.3) also on the codes "
                                    "the agent acts from while collecting and evaluating; the paper adds it "
                                    "during training only.")
    actor_entropy: float = _f(0.0, "Not in the paper (DreamerV2's actor entropy bonus): eta in "
                                   "-(V_lambda + eta * H[pi]), H estimated by -log pi(a) of the imagined action.")
    return_norm: str = _f("none", "Not in the paper: none | percentile (DreamerV3: the actor's returns divided by "
                                  "max(1, S), S an EMA of the 95th minus the 5th percentile of the lambda-returns).")
    return_norm_decay: float = _f(0.99, "EMA decay of the percentile range of return_norm = percentile.")
    critic_ema: float = _f(0.0, "Not in the paper: > 0 makes the target critic a slow EMA of the critic, moved by "
                                "this fraction every update (DreamerV3: 0.02), instead of a copy every "
                                "target_every updates; the lambda-returns bootstrap from it.")
    critic_reg: float = _f(0.0, "Weight of DreamerV3's regulariser that pulls the critic toward the slow EMA "
                                "critic's values (its weight 1; needs critic_ema > 0).")
    reset_every: int = _f(0, "Not in the paper (Nikishin et al. 2022, the primacy bias): re-initialise the "
                              "actor and the critic, with the target critic, their optimisers and the return "
                              "scale, every N env steps, keeping the world model and the replay (0: never).")


@dataclass(frozen=True)
class SacConfig:
    """The model-free baselines (``curl``, ``dbc``; :mod:`tpc_core.sac`): SAC from stacked pixel frames with an
    auxiliary representation loss. Defaults: CURL's and DBC's published scripts (docs/MODEL.md)."""

    frame_stack: int = _f(3, "Frames stacked on the channel axis (the observation is the last N frames).")
    feature_dim: int = _f(50, "Encoder feature size (Linear after the convs, then LayerNorm).")
    conv_channels: int = _f(32, "Channels of each 3x3 conv layer (the first with stride 2, the rest stride 1).")
    conv_layers: int = _f(4, "Conv layers of the encoder.")
    hidden: int = _f(1024, "Units of the actor's and the critics' hidden layers.")
    actor_lr: float = _f(1e-3, "Adam learning rate of the actor.")
    critic_lr: float = _f(1e-3, "Adam learning rate of the critics (and the encoder, through them).")
    encoder_lr: float = _f(1e-3, "Adam learning rate of the encoder's auxiliary loss (CURL's, DBC's).")
    alpha_lr: float = _f(1e-4, "Adam learning rate of the temperature (beta1 = alpha_beta).")
    alpha_beta: float = _f(0.5, "Adam beta1 of the temperature.")
    init_temperature: float = _f(0.1, "Initial entropy temperature alpha.")
    discount: float = _f(0.99, "Discount of the soft Bellman target.")
    critic_tau: float = _f(0.01, "Soft target update rate of the critics.")
    encoder_tau: float = _f(0.05, "Soft target update rate of the encoder.")
    actor_every: int = _f(2, "Update the actor (and temperature) every N updates.")
    target_every: int = _f(2, "Soft-update the targets every N updates.")
    log_std_min: float = _f(-10.0, "Lower bound of the actor's log std (tanh-rescaled).")
    log_std_max: float = _f(2.0, "Upper bound of the actor's log std.")
    crop_pad: int = _f(4, "CURL's random crop at 64x64: pad each side by N (edge pixels), crop back to 64 (0: off).")
    transition_hidden: int = _f(512, "DBC: units of the transition model and the reward decoder.")
    decoder_weight_decay: float = _f(1e-7, "DBC: weight decay of the transition model and reward decoder.")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation, data collection and book-keeping."""

    steps: int = _f(100_000, "Total environment steps (physics steps, counting action repeat).")
    batch: int = _f(250, "Sequences per batch.")
    seq_len: int = _f(50, "Steps per sequence.")
    prefill_episodes: int = _f(5, "Random-action episodes collected before learning.")
    updates_per_episode: int = _f(100, "Gradient updates after each collected episode (paper: 100 per 1000 steps).")
    model_lr: float = _f(6e-4, "Adam learning rate of the world model.")
    actor_lr: float = _f(8e-5, "Adam learning rate of the actor.")
    value_lr: float = _f(8e-5, "Adam learning rate of the value model.")
    adam_eps: float = _f(1e-7, "Adam epsilon (Dreamer: 1e-7).")
    grad_clip: float = _f(100.0, "Gradient-norm clip of each optimiser.")
    pretrain_updates: int = _f(0, "Authors' code only: world-model-only updates after prefill (theirs: 2000).")
    frozen_model: str = _f("", "A diagnosis: the path of a checkpoint whose world model this run loads and keeps "
                               "fixed, so that only the actor and the value learn (the behaviour learner on a given "
                               "world model). Empty: the world model learns.")
    eval_every: int = _f(10_000, "Evaluate every N environment steps.")
    eval_episodes: int = _f(1, "Episodes per evaluation (paper: 1).")
    checkpoint_every: int = _f(1, "Write the resumable checkpoint every N collected episodes.")
    precision: str = _f("auto", "auto (the fastest on this machine: bf16-conv only where bf16 is native; "
                                "tpc_core.precision) | fp32 | fp32-cl (fp32, channels_last conv nets) | bf16-conv "
                                "(bf16 autocast + channels_last on the conv nets).")
    device: str = _f("auto", "auto (cuda if available) | cpu | cuda.")
    threads: int = _f(0, "torch CPU threads (0: torch default).")
    seed: int = _f(0, "Seed of networks, replay sampling and the environments.")


@dataclass(frozen=True)
class Config:
    """Everything a run needs; stored whole in every checkpoint."""

    preset: str = _f("cpu", "Name of the preset these values started from.")
    method: str = _f("tpc", "Name of the method (see METHODS).")
    env: EnvConfig = field(default_factory=EnvConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    sac: SacConfig = field(default_factory=SacConfig)
    train: TrainConfig = field(default_factory=TrainConfig)


# ---------------------------------------------------------------------------------------------- methods
_TPC_SCALES = {"tpc": 1.0, "consistency": 0.1, "spc": 1.0, "reward": 1.0}

#: Each method is a set of objective fields; ablations differ from ``tpc`` only in a scale or a flag.
METHODS: dict[str, dict[str, Any]] = {
    "tpc": dict(name="tpc", scales=_TPC_SCALES),
    # SPC ablation (paper 5.3): the temporal InfoNCE switched off; consistency still trains the prior.
    "spc": dict(name="tpc", scales={**_TPC_SCALES, "tpc": 0.0}),
    # Unstable-TPC (paper 5.3): no static predictive coding, so nothing stops the map from collapsing.
    "unstable_tpc": dict(name="tpc", scales={**_TPC_SCALES, "spc": 0.0}),
    "tpc_no_smoothing": dict(name="tpc", scales=_TPC_SCALES, smoothing=False),
    "tpc_separate_reward": dict(name="tpc", scales=_TPC_SCALES, reward_grad_to_encoder=False),
    # Dreamer (Hafner et al. 2020): reconstruction + KL with free nats + reward, stochastic posterior.
    "dreamer": dict(name="dreamer", scales={"recon": 1.0, "kl": 1.0, "reward": 1.0},
                    posterior="stochastic", smoothing=False),
    # CVRL (Ma et al. 2020): bilinear contrastive critic between observation embedding and state + KL.
    "cvrl": dict(name="cvrl", scales={"contrastive": 1.0, "kl": 1.0, "reward": 1.0},
                 posterior="stochastic", smoothing=False),
    # the model-free baselines (paper sec. 5 and appendix; tpc_core.sac): SAC from pixels, no world model, no
    # imagination; the scales weigh their auxiliary loss against the critic's
    # CURL (Laskin et al. 2020): a contrastive term between two crops, bilinear similarity, momentum key encoder.
    "curl": dict(name="curl", scales={"curl": 1.0}, posterior="stochastic", smoothing=False),
    # DBC (Zhang et al. 2021): the bisimulation metric in the encoder's features, a learned dynamics and reward.
    "dbc": dict(name="dbc", scales={"bisim": 1.0, "transition": 1.0, "reward": 1.0}, posterior="stochastic",
                smoothing=False),
}
#: Methods without a world model (SAC from pixels, :mod:`tpc_core.sac`).
MODEL_FREE = ("curl", "dbc")

#: Changes that a method implies beyond the objective (Dreamer keeps a 0.1 minimum std, no target net).
_METHOD_EXTRAS: dict[str, dict[str, dict[str, Any]]] = {
    "dreamer": {"model": {"min_std": 0.1}, "behavior": {"target_every": 0}},
    "cvrl": {"model": {"min_std": 0.1}, "behavior": {"target_every": 0}},
}

#: The model-free baselines per preset (applied after the preset and the method). Both: one frame per 8 physics
#: steps (their papers' action repeat on cartpole), replay windows of frame_stack + 1 frames, one update per agent
#: step (125 per 1,000-step episode) after 1,000 random agent steps (8 episodes). ``paper``: the published
#: recipes, batch 128 (DBC's paper: lr 1e-5 for critic, actor and encoder, tau 0.005 for Q and the encoder,
#: log std in [-5, 2]; CURL's scripts: lr 1e-3, tau 0.01 / 0.05, log std in [-10, 2]). ``cpu``: the scripts'
#: rates and update ratio, the batch sized for 100k env steps in 90 min on 2 cores: CURL 32 (its key encoder and
#: contrastive pass cost ~0.26-0.38 s per update there), DBC 64 (~0.28-0.30 s; docs/EXPERIMENTS.md). ``debug``:
#: seconds.
_SAC_STEPS = {"env": {"action_repeat": 8}, "train": {"seq_len": 4, "updates_per_episode": 125, "prefill_episodes": 8}}
_SAC_PRESETS: dict[str, dict[str, dict[str, dict[str, Any]]]] = {
    "paper": {"curl": {**_SAC_STEPS, "train": {**_SAC_STEPS["train"], "batch": 128}},
              "dbc": {**_SAC_STEPS, "train": {**_SAC_STEPS["train"], "batch": 128},
                      "sac": {"actor_lr": 1e-5, "critic_lr": 1e-5, "encoder_lr": 1e-5, "critic_tau": 0.005,
                              "encoder_tau": 0.005, "log_std_min": -5.0}}},
    "cpu": {m: {**_SAC_STEPS, "train": {**_SAC_STEPS["train"], "batch": b}} for m, b in (("curl", 32), ("dbc", 64))},
    "debug": {m: {"env": {"action_repeat": 8}, "train": {"seq_len": 4},
                  "sac": {"feature_dim": 8, "conv_channels": 4, "conv_layers": 2, "hidden": 16,
                          "transition_hidden": 16, "actor_every": 1, "target_every": 1}} for m in ("curl", "dbc")},
}


# ---------------------------------------------------------------------------------------------- presets
def _paper() -> Config:
    """Every hyperparameter as published (appendix A); needs a GPU (one update ~19 s on 2 CPU cores).

    1M env steps, the length of the paper's curves and of the authors' config (the appendix's table says 2M);
    where the paper is silent, the authors' code: the mode action approximated from samples, and imagination
    from 2,500 start states (theirs: the first 50 sequences x 50 steps of the 250 x 50 batch; here 2,500 drawn
    from it at random; Dreamer's 50 x 50 batch is exactly that many)."""
    # precision auto: fp32 on CUDA, as published
    return Config(preset="paper", env=EnvConfig(clips="natural"),
                  behavior=BehaviorConfig(mode="samples", start_states=2500),
                  train=TrainConfig(steps=1_000_000, precision="auto"))


def _cpu_v1() -> Config:
    """The first ``cpu`` preset, that every checkpoint before the competent-agents screen (issue 41) was trained
    with: 100k env steps of cartpole in about an hour on 2 CPU cores (docs/RESULTS.md, Speed).

    - ``train.precision = auto`` (:mod:`tpc_core.precision`): the fastest precision of this machine.
    - conv depth 16, 200-unit heads, batch 32 x 32, imagination from 256 sampled start states, 70 updates per
      episode: sized so that an update fits the 2-core budget.
    - actor entropy bonus 0.01 (not in the paper; DreamerV2's): without it the actor saturates on the untrained
      model within the first updates and collects constant-push episodes for ~30k env steps.
    - InfoNCE candidates from the whole batch (``objective.negatives = "batch"``, K = B*T; not the paper's
      eq. 4, K = B; ``--objective.negatives step`` restores it): at B = 32 the paper's candidates are too easy.

    The measurements behind each choice, and the alternatives tried: docs/EXPERIMENTS.md, "The cpu preset".
    """
    return Config(
        preset="cpu_v1",
        env=EnvConfig(clips="natural"),
        objective=ObjectiveConfig(negatives="batch"),
        model=ModelConfig(depth=16, units=200),
        behavior=BehaviorConfig(start_states=256, actor_entropy=0.01),
        train=TrainConfig(batch=32, seq_len=32, updates_per_episode=70, precision="auto", threads=2),
    )


def _cpu_v2() -> Config:
    """The competent-agents screen's second preset (issue 41; docs/EXPERIMENTS.md, "Competent agents at CPU
    scale"): ``cpu_v1`` with the changes its first two stages kept, shared by every world-model method. Called
    ``cpu`` until the third stage kept DreamerV2's actor; the third stage's baseline.

    - symlog two-hot reward and value heads (DreamerV3; ``model.reward_head``, ``model.value_head``): both TPC
      seeds above the old preset's better seed at 50k env steps (211.7, 238.4 against 170.2, 81.1), and both
      Dreamer seeds (225.9, 165.1 against 123.1, 74.2).
    - a slow EMA critic with its regulariser (DreamerV3; ``behavior.critic_ema`` 0.02, ``behavior.critic_reg`` 1):
      both TPC seeds above the old preset's better seed (265.2, 177.8 against 170.2), Dreamer's seed 0 within
      the old preset's spread (87.7 against 123.1, 74.2).
    - LayerNorm + SiLU in every MLP and a LayerNorm GRU (DreamerV3, DreamerV2; ``model.norm_act`` ln_silu,
      ``model.gru`` ln_gru): both Dreamer seeds above the old preset's better seed (138.6, 192.2 against 123.1),
      TPC's seed 0 within the old preset's spread (166.1 against 170.2, 81.1).
    - 5 evaluation episodes per 10k env steps (``train.eval_episodes``; 1 before): one episode's return moved by
      up to 170 between neighbouring evaluations, so a curve of single episodes could not be trusted.

    Measured and not kept: DreamerV2's truncated-Normal actor collecting its mode, a 5-step horizon, DreamerV3's
    return normalisation, KL balancing with free nats, 100 world-model-only updates after prefill; DreamerV2's
    replay (16 x 50, 100 updates per episode) and imagination from every posterior state were over the wall-time
    budget.
    """
    model = {"reward_head": "twohot", "value_head": "twohot", "norm_act": "ln_silu", "gru": "ln_gru"}
    return replace(_cpu_v1(), preset="cpu_v2", model=model, behavior={"critic_ema": 0.02, "critic_reg": 1.0},
                   train={"eval_episodes": 5})


def _cpu() -> Config:
    """The default on 2 CPU cores: ``cpu_v2`` with the change the screen's third stage kept (issue 41;
    docs/EXPERIMENTS.md, "Competent agents at CPU scale"), shared by every world-model method:

    - DreamerV2's actor as it collects: a Normal truncated to [-1, 1] (``model.actor_dist`` trunc_normal) whose
      samples are the collecting actions, with no added noise (``behavior.collect`` sample,
      ``behavior.expl_noise`` 0). Screen scores at 50k env steps: both TPC seeds above ``cpu_v2``'s better seed
      (225.0, 207.8 against 166.8, 118.9) and both Dreamer seeds (166.0, 147.6 against 124.3, 58.9); wall time
      1.01x (TPC) and 1.04x (Dreamer) on the same seed.

    Measured in the third stage and not kept: the old MSE critic, a 3x entropy bonus (below the baseline's
    seed 1 on TPC); a reset of the behaviour learner at 50k env steps (n = 1, no gain).
    """
    return replace(_cpu_v2(), preset="cpu", model={"actor_dist": "trunc_normal"},
                   behavior={"collect": "sample", "expl_noise": 0.0})


def _debug() -> Config:
    """Trains end to end in seconds: tiny nets, short episodes, a handful of updates."""
    return Config(
        preset="debug",
        env=EnvConfig(task="cartpole_balance", episode_steps=40, clips="natural"),
        model=ModelConfig(code_dim=8, deter_dim=16, hidden=16, depth=4, units=16,
                          reward_layers=1, value_layers=1, actor_layers=1),
        behavior=BehaviorConfig(horizon=4, start_states=16, target_every=2),
        train=TrainConfig(steps=120, batch=4, seq_len=8, prefill_episodes=2, updates_per_episode=2,
                          eval_every=80, precision="fp32", threads=1),
    )


#: ``cpu_v1`` reproduces the checkpoints trained before the competent preset, ``cpu_v2`` those of its second
#: version (their cards store every value too).
PRESETS = {"paper": _paper, "cpu": _cpu, "cpu_v2": _cpu_v2, "cpu_v1": _cpu_v1, "debug": _debug}
#: A preset that shares another's method-specific sizes (Dreamer's batch, the model-free recipes).
_SIZES_OF = {"cpu_v1": "cpu", "cpu_v2": "cpu"}

#: Dreamer's batch: 50 x 50 as published (TPC 250 x 50). On 2 CPU cores its decoder makes an update ~2.6x a TPC
#: update at batch 32 (1.00 s vs 0.38 s); at 16 x 32 it is 0.51 s, so 100k env steps fit in ~62 min
#: (``scripts/bench_agent.py``). The paper too gives Dreamer the smaller batch.
_DREAMER_BATCH = {"paper": 50, "cpu": 16}


def replace(obj: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` that accepts nested dicts for nested dataclass fields."""
    out = {}
    for key, value in changes.items():
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current) and isinstance(value, dict):
            out[key] = replace(current, **value)
        else:
            out[key] = value
    return dataclasses.replace(obj, **out)


#: InfoNCE candidate sets (``objective.negatives``; see :func:`tpc_core.objectives.gaussian_nce`).
NEGATIVES = ("step", "batch")
#: DMC tasks by name: (domain, task) of dm_control's suite (the envs build them; listed here so that a config
#: is checked without importing MuJoCo).
TASKS: dict[str, tuple[str, str]] = {
    "cartpole_swingup": ("cartpole", "swingup"),
    "cheetah_run": ("cheetah", "run"),
    "walker_run": ("walker", "run"),
    "pendulum_swingup": ("pendulum", "swingup"),
    "hopper_hop": ("hopper", "hop"),
    "cup_catch": ("ball_in_cup", "catch"),
    "cartpole_balance": ("cartpole", "balance"),
}
BACKGROUND_NAMES = ("none", "video", "random", "motion", "dial")
#: Bundled clip sets (``env.clips``; :mod:`tpc_core.envs.corpus`) and the backgrounds that use them.
CLIP_SETS = ("natural", "legacy")
CLIP_BACKGROUNDS = ("video", "random", "dial")
#: The dial's settings that the app and the study offer (``dial@p``: the dial background at ``jump_p = p``;
#: :func:`tpc_core.envs.backgrounds.parse_setting`).
DIAL_SETTINGS = ("dial@0", "dial@0.5", "dial@1")
MASK_MODES = ("segmentation", "color_key")
#: ``env.obs``: what the agent sees, the rendered frames or (a diagnosis) the task's state vector.
OBS_KINDS = ("pixels", "state")
#: ``model.actor_dist``: Dreamer's tanh-squashed Normal (the paper's), or DreamerV2's truncated Normal.
ACTOR_DISTS = ("tanh_normal", "trunc_normal")
#: ``behavior.return_norm``: the paper's plain returns, or DreamerV3's percentile-range normalisation.
RETURN_NORMS = ("none", "percentile")
#: ``model.norm_act``: the hidden layers of every MLP (Dreamer's ELU, or DreamerV3's LayerNorm + SiLU).
NORM_ACTS = ("elu", "ln_silu")
#: ``model.gru``: the RSSM's recurrent cell (the paper's GRU, or DreamerV2's LayerNorm GRU).
GRUS = ("gru", "ln_gru")
OBJECTIVE_NAMES = ("tpc", "dreamer", "cvrl", "curl", "dbc")
#: The terms each objective family returns (``objective.scales`` must name exactly these).
OBJECTIVE_TERMS = {"tpc": {"tpc", "consistency", "spc", "reward"}, "dreamer": {"recon", "kl", "reward"},
                   "cvrl": {"contrastive", "kl", "reward"}, "curl": {"curl"},
                   "dbc": {"bisim", "transition", "reward"}}
#: Enumerated fields and their values.
CHOICES: dict[str, tuple[str, ...]] = {
    "env.task": tuple(TASKS), "env.background": BACKGROUND_NAMES, "env.mask_mode": MASK_MODES,
    "env.clips": CLIP_SETS, "env.obs": OBS_KINDS,
    "model.init": ("glorot", "torch"), "objective.name": OBJECTIVE_NAMES,
    "objective.posterior": ("deterministic", "stochastic"), "objective.negatives": NEGATIVES,
    "behavior.collect": ("mode", "sample"), "behavior.mode": ("tanh", "samples"), "train.precision": PRECISIONS,
    "model.actor_dist": ACTOR_DISTS, "behavior.return_norm": RETURN_NORMS, "model.norm_act": NORM_ACTS,
    "model.gru": GRUS, "model.reward_head": ("gaussian", "twohot"), "model.value_head": ("mse", "twohot"),
}
#: Integer fields and their bounds (inclusive): sizes are positive and small enough that building the networks
#: cannot take a machine's memory (a crafted checkpoint's config is checked before anything is allocated).
BOUNDS: dict[str, tuple[int, int]] = {
    "env.image_size": (64, 64), "env.action_repeat": (1, 100), "env.episode_steps": (2, 100_000),
    "model.code_dim": (1, 1024), "model.deter_dim": (1, 4096), "model.hidden": (1, 4096),
    "model.depth": (1, 256), "model.units": (1, 4096), "model.reward_layers": (0, 16),
    "model.value_layers": (0, 16), "model.actor_layers": (0, 16),
    "objective.warmup": (0, 1000),
    "behavior.horizon": (1, 1000), "behavior.target_every": (0, 10**9), "behavior.start_states": (0, 10**6),
    "behavior.reset_every": (0, 10**9),
    "train.steps": (0, 10**9), "train.batch": (1, 4096), "train.seq_len": (2, 1000),
    "train.prefill_episodes": (0, 10**6), "train.updates_per_episode": (0, 10**6),
    "train.pretrain_updates": (0, 10**7), "train.eval_every": (1, 10**9), "train.eval_episodes": (0, 10**4),
    "train.checkpoint_every": (1, 10**6), "train.threads": (0, 1024), "train.seed": (0, 2**63 - 1),
    "sac.frame_stack": (1, 16), "sac.feature_dim": (1, 4096), "sac.conv_channels": (1, 512), "sac.conv_layers": (1, 8),
    "sac.hidden": (1, 8192), "sac.actor_every": (1, 10**6), "sac.target_every": (1, 10**6),
    "sac.crop_pad": (0, 16), "sac.transition_hidden": (1, 8192),
}
#: Float fields that must be finite and inside (low, high), bounds inclusive.
FLOAT_BOUNDS: dict[str, tuple[float, float]] = {
    "env.jump_p": (0.0, 1.0),
    "model.min_std": (0.0, 10.0), "model.actor_init_std": (1e-6, 100.0), "model.actor_mean_scale": (1e-6, 100.0),
    "objective.target_noise": (0.0, 10.0), "objective.spc_std": (1e-6, 100.0), "objective.free_nats": (0.0, 1e4),
    "objective.center_norm": (0.0, 1e6), "behavior.gamma": (0.0, 1.0), "behavior.lam": (0.0, 1.0),
    "behavior.expl_noise": (0.0, 10.0), "behavior.actor_entropy": (0.0, 100.0),
    "behavior.return_norm_decay": (0.0, 1.0), "objective.kl_balance": (0.0, 1.0), "behavior.critic_ema": (0.0, 1.0),
    "behavior.critic_reg": (0.0, 1e6),
    "train.model_lr": (0.0, 1.0), "train.actor_lr": (0.0, 1.0), "train.value_lr": (0.0, 1.0),
    "train.adam_eps": (0.0, 1.0), "train.grad_clip": (0.0, 1e12),
    "sac.actor_lr": (0.0, 1.0), "sac.critic_lr": (0.0, 1.0), "sac.encoder_lr": (0.0, 1.0), "sac.alpha_lr": (0.0, 1.0),
    "sac.alpha_beta": (0.0, 1.0), "sac.init_temperature": (1e-8, 1e3), "sac.discount": (0.0, 1.0),
    "sac.critic_tau": (0.0, 1.0), "sac.encoder_tau": (0.0, 1.0), "sac.log_std_min": (-20.0, 0.0),
    "sac.log_std_max": (-5.0, 10.0), "sac.decoder_weight_decay": (0.0, 1.0),
}


def _get(cfg: Config, path: str) -> Any:
    node: Any = cfg
    for part in path.split("."):
        node = getattr(node, part)
    return node


def validate(cfg: Config) -> Config:
    """The one check of a config (the CLI, :func:`make_config` and checkpoint loading call it before any network
    is built): every enumerated field, every size inside its bounds, the objective's terms, and the batch that
    feeds the objective. ``ValueError`` names the field; returns ``cfg``."""
    import math

    if cfg.method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}; got {cfg.method!r}")
    if cfg.preset not in PRESETS:
        raise ValueError(f"preset must be one of {', '.join(PRESETS)}; got {cfg.preset!r}")
    for path, valid in CHOICES.items():
        value = _get(cfg, path)
        if path == "train.precision":
            validate_precision(value)
        elif value not in valid:
            raise ValueError(f"{path} must be one of {', '.join(valid)}; got {value!r}")
    for path, (low, high) in BOUNDS.items():
        value = _get(cfg, path)
        if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
            raise ValueError(f"{path} must be an integer from {low} to {high}; got {value!r}")
    for path, (low, high) in FLOAT_BOUNDS.items():
        value = _get(cfg, path)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not low <= value <= high:
            raise ValueError(f"{path} must be a finite number from {low:g} to {high:g}; got {value!r}")
    device = cfg.train.device
    if not isinstance(device, str) or not (device in ("auto", "cpu", "cuda") or device.startswith("cuda:")):
        raise ValueError(f"train.device must be auto, cpu, cuda or cuda:N; got {device!r}")
    o, t = cfg.objective, cfg.train
    scales = o.scales
    if not isinstance(scales, dict) or set(scales) != OBJECTIVE_TERMS[o.name] or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in scales.values()):
        raise ValueError(f"objective.scales must give a finite number for each term of {o.name!r}: "
                         f"{sorted(OBJECTIVE_TERMS[o.name])}; got {scales!r}")
    if cfg.behavior.critic_reg and not cfg.behavior.critic_ema:
        raise ValueError("behavior.critic_reg pulls the critic toward the slow EMA critic: it needs "
                         "behavior.critic_ema > 0")
    if o.name == "tpc" and t.seq_len <= o.warmup:
        raise ValueError(f"train.seq_len ({t.seq_len}) must exceed objective.warmup ({o.warmup}): the temporal "
                         "terms skip the first warmup steps of each sequence")
    if t.batch < 2:
        raise ValueError(f"train.batch must be >= 2 (the other sequences are the negatives), got {t.batch}")
    if cfg.sac.log_std_min >= cfg.sac.log_std_max:
        raise ValueError(f"sac.log_std_min ({cfg.sac.log_std_min:g}) must be below sac.log_std_max "
                         f"({cfg.sac.log_std_max:g})")
    if cfg.behavior.reset_every and o.name in MODEL_FREE:
        raise ValueError(f"behavior.reset_every re-initialises the behaviour learner of a world model; method "
                         f"{cfg.method!r} has none (its SAC learner is configured under sac.*)")
    if t.frozen_model and o.name in MODEL_FREE:
        raise ValueError(f"train.frozen_model needs a world model; method {cfg.method!r} has none")
    if o.name in MODEL_FREE and t.seq_len != cfg.sac.frame_stack + 1:
        raise ValueError(f"train.seq_len ({t.seq_len}) must be sac.frame_stack + 1 ({cfg.sac.frame_stack + 1}) "
                         f"for {o.name}: a replay window is the stacked frames and the next one")
    if cfg.env.obs == "state" and (o.name in MODEL_FREE or cfg.env.background != "none"):
        raise ValueError("env.obs = state (the task's state vector) is for the world-model methods on the standard "
                         f"background (there is no frame to show a background in); got method {cfg.method!r}, "
                         f"background {cfg.env.background!r}")
    if cfg.env.video_dir is not None and not isinstance(cfg.env.video_dir, str):
        raise ValueError(f"env.video_dir must be a path or None; got {cfg.env.video_dir!r}")
    return cfg


#: The former name of :func:`validate`.
check_shapes = validate


def make_config(preset: str = "cpu", method: str = "tpc", **changes: Any) -> Config:
    """A preset with a method applied, then ``changes`` (nested dicts) on top."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; valid: {', '.join(PRESETS)}")
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; valid: {', '.join(METHODS)}")
    cfg = PRESETS[preset]()
    cfg = replace(cfg, method=method, objective=dict(METHODS[method]), **_METHOD_EXTRAS.get(method, {}))
    sizes = _SIZES_OF.get(preset, preset)
    if method == "dreamer" and sizes in _DREAMER_BATCH:
        cfg = replace(cfg, train={"batch": _DREAMER_BATCH[sizes]})
    if method in MODEL_FREE:
        cfg = replace(cfg, **_SAC_PRESETS[sizes][method])
    cfg = replace(cfg, **changes) if changes else cfg
    return validate(cfg)


def eval_split(cfg: Config) -> str:
    """Evaluation uses the held-out clips where the background shows clips (video, random)."""
    return "test" if cfg.env.background in CLIP_BACKGROUNDS else "train"


def to_dict(cfg: Config) -> dict[str, Any]:
    """Plain JSON-able dict of a config."""
    return dataclasses.asdict(cfg)


def from_dict(data: dict[str, Any]) -> Config:
    """Inverse of :func:`to_dict`; unknown keys raise ``ValueError`` (mismatched checkpoint or typo)."""

    def build(cls: type, values: dict[str, Any]) -> Any:
        names = {f.name: f for f in dataclasses.fields(cls)}
        unknown = set(values) - set(names)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
        kwargs = {}
        for key, value in values.items():
            default = getattr(cls(), key)
            kwargs[key] = build(type(default), value) if dataclasses.is_dataclass(default) else value
        return cls(**kwargs)

    return build(Config, data)


def setting(data: dict[str, Any], ignore: tuple[str, ...] = ("steps", "device", "threads", "precision")
            ) -> dict[str, Any]:
    """A stored config as JSON types, rebuilt (a field added since it was written counts as its default, the
    behaviour before the field) and without the ``train`` fields named in ``ignore``: two runs with equal
    settings differ only in those (add ``"seed"`` to compare seeds of one setting). Precision is a speed
    choice of the machine (tpc_core.precision), not part of the algorithm. ``env.clips`` counts only where the
    background shows bundled clips, ``env.jump_p`` only under the dial background. The preset's name does not
    count, its values do: a ``cpu`` run from before the competent preset equals the same run on ``cpu_v1``."""
    out = json.loads(json.dumps(to_dict(from_dict(data))))
    out.pop("preset")
    for key in ignore:
        out["train"].pop(key)
    if out["env"]["background"] not in CLIP_BACKGROUNDS or out["env"]["video_dir"] is not None:
        out["env"].pop("clips")
    if out["env"]["background"] != "dial":
        out["env"].pop("jump_p")
    return out
