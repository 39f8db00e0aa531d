"""The agent: world model (encoder + RSSM + heads) and behaviour (actor, value), one ``train_step``,
and ``act`` / ``imagine`` for rollouts and analysis."""

from __future__ import annotations

import contextlib
import copy
import math
import warnings
from collections.abc import Iterator
from typing import NamedTuple

import torch
from torch import nn

from . import behavior, twohot
from .config import Config, ObjectiveConfig, validate
from .nets import Actor, ConvDecoder, ConvEncoder, StateEncoder, glorot_init, mlp, preprocess
from .objectives import OBJECTIVES, ModelOutput, effective_scales
from .precision import Precision, resolve, workload
from .rssm import RSSM, Latent


def resolve_device(name: str) -> torch.device:
    """``auto`` picks CUDA when available."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but torch.cuda.is_available() is False")
    return torch.device(name)


@contextlib.contextmanager
def frozen(*modules: nn.Module) -> Iterator[None]:
    """Stop parameter gradients of ``modules`` (activations still carry gradients through them)."""
    params = [p for m in modules for p in m.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class Imagination(NamedTuple):
    """What :meth:`Agent.imagine_returns` imagined; time-major."""

    states: Latent  # steps 1..H
    actions: torch.Tensor  # (H, N, A) taken at steps 0..H-1
    returns: torch.Tensor  # (H-1, N) lambda-returns of steps 1..H-1
    reward: torch.Tensor  # (H, N) imagined rewards of steps 1..H
    mean: torch.Tensor  # (H, N, A) the actor's pre-squash mean at steps 0..H-1
    std: torch.Tensor  # (H, N, A) and its std
    neg_log_prob: torch.Tensor | None  # (H, N) -log pi(a_t), only with the entropy bonus


def nce_bounds(objective: ObjectiveConfig, steps: int, batch: int) -> dict[str, float]:
    """``log K`` of each InfoNCE term of the TPC family (``bound/<term>``, next to ``term/<term>``): an InfoNCE
    estimate never exceeds log K, the number of candidates per positive (paper eq. 4), so ``term/tpc`` against
    ``bound/tpc`` shows how close the temporal bound is to saturating. Empty for the other objectives."""
    if objective.name != "tpc":
        return {}
    w = objective.warmup
    k = {"tpc": batch if objective.negatives == "step" else (steps - w) * batch,
         "spc": batch if objective.negatives == "step" else steps * batch}
    return {f"bound/{name}": math.log(v) for name, v in k.items()}


def head_size(kind: str) -> int:
    """Outputs of a reward or value head: one mean, or DreamerV3's two-hot bins (:mod:`tpc_core.twohot`)."""
    return twohot.BINS if kind == "twohot" else 1


def head_mean(out: torch.Tensor, kind: str) -> torch.Tensor:
    """A reward or value head's prediction from its outputs ``(..., head_size(kind))``."""
    return twohot.decode(out) if kind == "twohot" else out.squeeze(-1)


def _zero_last(head: nn.Sequential) -> None:
    """Zero the last layer of a head (DreamerV3's two-hot heads start at a flat prediction of 0)."""
    nn.init.zeros_(head[-1].weight)
    nn.init.zeros_(head[-1].bias)


class WorldModel(nn.Module):
    """Encoder, RSSM, reward head, and the objective's extra parts (Dreamer's decoder, CVRL's critic W)."""

    def __init__(self, cfg: Config, action_dim: int, precision: Precision):
        """``precision``: the resolved precision of the conv nets (the Agent resolves ``cfg.train.precision``)."""
        super().__init__()
        m, o = cfg.model, cfg.objective
        self.cfg = cfg
        self.precision = precision
        self.obs_kind = cfg.env.obs  # pixels, or (a diagnosis) the task's state vector read by MLPs
        if self.obs_kind == "state":
            from .envs.dmc import state_dim

            dim = state_dim(cfg.env.task)
            self.encoder: nn.Module = StateEncoder(dim, m.hidden, m.hidden, m.norm_act)
        else:
            self.encoder = ConvEncoder(m.depth, cfg.env.image_size)
        self.rssm = RSSM(m.code_dim, m.deter_dim, m.hidden, action_dim, self.encoder.embed_dim,
                         o.posterior, m.min_std, o.smoothing, m.norm_act, m.gru)
        self.reward = mlp(self.rssm.feat_dim, m.units, m.reward_layers, head_size(m.reward_head), m.norm_act)
        self.decoder: nn.Module | None = None
        if o.name == "dreamer":
            self.decoder = (mlp(self.rssm.feat_dim, m.hidden, 2, dim, m.norm_act) if self.obs_kind == "state"
                            else ConvDecoder(self.rssm.feat_dim, m.depth))
        self.bilinear = (nn.Parameter(torch.randn(self.encoder.embed_dim, self.rssm.feat_dim) * 1e-3)
                         if o.name == "cvrl" else None)
        channels_last = self.precision.channels_last
        self.encoder.channels_last = channels_last
        if isinstance(self.decoder, ConvDecoder):
            self.decoder.channels_last = channels_last
        # the weights move to channels_last in Agent, after their initialisation: filling a channels_last
        # tensor draws in memory order, so the same seed would give other weights than in fp32

    def conv_autocast(self) -> contextlib.AbstractContextManager:
        """bf16 autocast for the conv nets where the precision is bf16-conv."""
        return self.precision.autocast(next(self.parameters()).device.type)

    def prepare(self, obs: torch.Tensor, dtype: torch.dtype = torch.float32) -> torch.Tensor:
        """The encoder's input: uint8 frames preprocessed (:func:`~tpc_core.nets.preprocess`, as ``dtype``), or
        the state vector as float32."""
        return obs.float() if self.obs_kind == "state" else preprocess(obs, dtype)

    def embed(self, image: torch.Tensor) -> torch.Tensor:
        with self.conv_autocast():
            return self.encoder(image).float()

    def obs_input(self, embed: torch.Tensor) -> torch.Tensor:
        """What the posterior consumes: the code E(o_t) (deterministic) or the embedding (stochastic)."""
        return self.rssm.encode_code(embed) if self.rssm.posterior == "deterministic" else embed

    def decode(self, feat: torch.Tensor) -> torch.Tensor:
        with self.conv_autocast():
            return self.decoder(feat).float()

    def reward_mean(self, feat: torch.Tensor) -> torch.Tensor:
        return head_mean(self.reward(feat), self.cfg.model.reward_head)

    def forward(self, obs: torch.Tensor, action: torch.Tensor, reward: torch.Tensor) -> ModelOutput:
        """obs (T, B, H, W, 3) uint8, action (T, B, A), reward (T, B) -> :class:`ModelOutput`."""
        # bf16 frames where the conv nets run in bf16 and nothing else reads them (Dreamer's decoder target does)
        image = self.prepare(obs, torch.bfloat16 if self.precision.bf16 and self.decoder is None else torch.float32)
        embed = self.embed(image)
        states = self.rssm.observe(self.obs_input(embed), action)
        feat = states.feat()
        if not self.cfg.objective.reward_grad_to_encoder:
            feat = feat.detach()  # separate reward model: no reward gradient into encoder or dynamics
        out = self.reward(feat)
        logits = out if self.cfg.model.reward_head == "twohot" else None
        return ModelOutput(states, embed, image, reward, head_mean(out, self.cfg.model.reward_head),
                           decode=self.decode if self.decoder is not None else None, bilinear=self.bilinear,
                           reward_logits=logits, obs_dims=1 if self.obs_kind == "state" else 3)


class Agent(nn.Module):
    """World model + actor + value (+ target value), their optimisers, and the update rule."""

    def __init__(self, cfg: Config, action_dim: int, device: torch.device | str | None = None,
                 precision: str | None = None):
        """``precision`` overrides ``cfg.train.precision`` (a resumed run keeps its own); either is resolved on
        ``device`` (``auto``: the fastest on this machine, :mod:`tpc_core.precision`)."""
        super().__init__()
        self.cfg, self.action_dim = cfg, action_dim
        m, t = cfg.model, cfg.train
        validate(cfg)
        device = resolve_device(t.device) if device is None else torch.device(device)
        asked = cfg.train.precision if precision is None else precision
        if cfg.env.obs == "state":  # MLPs only: the precisions of the conv nets do not apply
            asked = "fp32"
        self.precision = Precision(resolve(asked, device, workload(cfg)))
        self.wm = WorldModel(cfg, action_dim, self.precision)
        self._build_behavior()
        if m.init == "glorot":  # the whole agent at once, in the order its parts were made (as every run so far)
            glorot_init(self)
        if m.reward_head == "twohot":
            _zero_last(self.wm.reward)
        self._finish_critic()
        if self.precision.channels_last:
            self.wm.to(memory_format=torch.channels_last)
        self.to(device)
        self.optims = {"model": torch.optim.Adam(self.wm.parameters(), lr=t.model_lr, eps=t.adam_eps)}
        self._behavior_optims()
        self.updates = 0
        self.skipped_updates = 0

    def _build_behavior(self) -> None:
        """A new actor and critic in PyTorch's default init (and the return scale, where asked)."""
        m = self.cfg.model
        feat = self.wm.rssm.feat_dim
        self.actor = Actor(feat, self.action_dim, m.units, m.actor_layers, m.actor_init_std, m.actor_mean_scale,
                           m.actor_dist, m.norm_act)
        self.value = mlp(feat, m.units, m.value_layers, head_size(m.value_head), m.norm_act)
        # only where asked: its buffers would be tensors that files written without the option do not have
        self.return_scale = (behavior.PercentileScale(self.cfg.behavior.return_norm_decay)
                             if self.cfg.behavior.return_norm == "percentile" else None)

    def _finish_critic(self) -> None:
        """A two-hot critic at zero logits, and the target critic as a copy of the critic."""
        if self.cfg.model.value_head == "twohot":
            _zero_last(self.value)
        self.target_value = copy.deepcopy(self.value).requires_grad_(False)

    def _behavior_optims(self) -> None:
        t = self.cfg.train
        self.optims["actor"] = torch.optim.Adam(self.actor.parameters(), lr=t.actor_lr, eps=t.adam_eps)
        self.optims["value"] = torch.optim.Adam(self.value.parameters(), lr=t.value_lr, eps=t.adam_eps)

    def reset_behavior(self) -> None:
        """``behavior.reset_every`` (Nikishin et al. 2022, against the primacy bias): a fresh actor, critic, target
        critic, return scale and their optimisers, initialised as at the start; the world model is kept."""
        device = self.device
        self._build_behavior()
        if self.cfg.model.init == "glorot":
            glorot_init(self.actor)
            glorot_init(self.value)
        self._finish_critic()
        self.to(device)  # the new parts; the world model is there already
        self._behavior_optims()

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    # ------------------------------------------------------------------------------------ learning
    def _optimize(self, name: str, loss: torch.Tensor, params: list[nn.Parameter]) -> tuple[float, bool]:
        """Backward, clip, step one optimiser; skips the step when the loss or the gradient is non-finite."""
        opt = self.optims[name]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(params, self.cfg.train.grad_clip)
        if not (torch.isfinite(loss) and torch.isfinite(norm)):
            opt.zero_grad(set_to_none=True)
            return float(norm), False
        opt.step()
        return float(norm), True

    def model_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict[str, torch.Tensor],
                                                                   ModelOutput]:
        """Weighted objective of one batch: ``loss = -sum_k scale_k * term_k`` (terms maximised)."""
        obs, action, reward = (batch[k].transpose(0, 1) for k in ("obs", "action", "reward"))
        out = self.wm(obs, action, reward)
        terms = OBJECTIVES[self.cfg.objective.name](out, self.cfg.objective)
        scales = effective_scales(self.cfg.objective, self.updates)
        if terms.keys() != scales.keys():
            raise KeyError(f"objective terms {sorted(terms)} do not match scales {sorted(scales)}")
        loss = -sum(scales[k] * v for k, v in terms.items())
        return loss, terms, out

    def imagine_returns(self, start: Latent) -> Imagination:
        """Imagine H steps with the actor from ``start`` (N, ...): states, actions, lambda-returns (H-1, N),
        imagined rewards, and the actor's output at each imagined step (for the entropy bonus and its
        diagnostics). Gradients reach the actor through the dynamics."""
        b = self.cfg.behavior
        params, neg_log_probs = [], []

        def policy(state: Latent) -> torch.Tensor:
            # the actor sees detached features (as Dreamer's and the authors' code): gradients reach it through
            # the dynamics from its actions to the later states, not back through its own inputs
            mean, std = self.actor.params(state.feat().detach())
            dist = self.actor.dist(mean, std)
            action = dist.rsample()
            params.append((mean, std))
            if b.actor_entropy:
                neg_log_probs.append(-dist.log_prob(action))
            return action

        states, actions = self.wm.rssm.imagine(start, policy, b.horizon)
        feat = states.feat()
        reward = self.wm.reward_mean(feat)
        # the hard-copied target critic supplies the bootstrap values; a slow EMA critic (DreamerV3) regularises
        # the critic instead, and the returns bootstrap from the critic itself
        critic = self.target_value if b.target_every and not b.critic_ema else self.value
        value = head_mean(critic(feat), self.cfg.model.value_head)
        returns = behavior.lambda_return(reward[:-1], value[1:], value[-1], b.gamma, b.lam)  # (H-1, N)
        mean, std = (torch.stack(x) for x in zip(*params, strict=True))
        return Imagination(states, actions, returns, reward, mean, std,
                           torch.stack(neg_log_probs) if neg_log_probs else None)

    def train_step(self, batch: dict[str, torch.Tensor], behave: bool = True) -> dict[str, float]:
        """One world-model update and (unless ``behave`` is False) one actor and one value update. With
        ``train.frozen_model`` the world model only filters the batch (its loss is logged, not optimised)."""
        metrics: dict[str, float] = {}
        learn_model = not self.cfg.train.frozen_model
        with contextlib.nullcontext() if learn_model else torch.no_grad():
            loss, terms, out = self.model_loss(batch)
        metrics.update({f"term/{k}": float(v.detach()) for k, v in terms.items()})
        metrics.update(nce_bounds(self.cfg.objective, *out.states.code.shape[:2]))
        metrics["loss/model"] = float(loss.detach())
        ok = True
        if learn_model:
            metrics["grad_norm/model"], ok = self._optimize("model", loss, list(self.wm.parameters()))
        skipped = not ok
        if behave:
            b = self.cfg.behavior
            start = out.states.map(lambda x: x.detach().flatten(0, 1))
            if b.start_states and b.start_states < start.deter.shape[0]:
                idx = torch.randperm(start.deter.shape[0], device=start.deter.device)[: b.start_states]
                start = start.map(lambda x: x[idx])
            with frozen(self.wm, self.value):
                im = self.imagine_returns(start)
                states, returns, reward = im.states, im.returns, im.reward
                weights = behavior.discount_weights(returns.shape[0], b.gamma, returns) if b.discount_weight else None
                # actions 0..H-2 lead to the states whose returns are optimised
                entropy = im.neg_log_prob[:-1] if im.neg_log_prob is not None else None
                scaled = returns
                if self.return_scale is not None:  # DreamerV3: returns / max(1, P95 - P5), entropy unscaled
                    scale = self.return_scale.update(returns)
                    scaled = returns / scale
                    metrics["imagine/return_scale"] = float(scale)
                a_loss = behavior.actor_loss(scaled, weights, entropy, b.actor_entropy)
            metrics["grad_norm/actor"], ok = self._optimize("actor", a_loss, list(self.actor.parameters()))
            metrics.update(self.actor.summarize(im.mean[:-1], im.std[:-1]))
            if entropy is not None:
                metrics["actor/entropy"] = float(entropy.detach().mean())
            skipped |= not ok
            feat = states.feat().detach()[:-1]
            kind = self.cfg.model.value_head
            slow = head_mean(self.target_value(feat), kind) if b.critic_reg else None
            if kind == "twohot":
                v_loss = behavior.twohot_value_loss(self.value(feat), returns, weights, slow, b.critic_reg)
            else:
                v_loss = behavior.value_loss(self.value(feat).squeeze(-1), returns, weights, slow, b.critic_reg)
            metrics["grad_norm/value"], ok = self._optimize("value", v_loss, list(self.value.parameters()))
            skipped |= not ok
            metrics.update({"loss/actor": float(a_loss.detach()), "loss/value": float(v_loss.detach()),
                            "imagine/reward": float(reward.detach().mean()),
                            "imagine/return": float(returns.detach().mean())})
            if b.critic_ema:
                behavior.ema_update(self.target_value, self.value, b.critic_ema)
            elif b.target_every and (self.updates + 1) % b.target_every == 0:
                self.target_value.load_state_dict(self.value.state_dict())
        s = out.states.map(torch.Tensor.detach)
        r, r_hat = out.reward.detach(), out.reward_mean.detach()
        metrics.update({"latent/code_std": float(s.code.std((0, 1)).mean()),
                        "latent/prior_std": float(s.prior_std.mean()),
                        "reward/r2": float(1 - (r - r_hat).pow(2).mean() / r.var().clamp_min(1e-8))})
        if skipped:
            self.skipped_updates += 1
            warnings.warn(f"non-finite loss or gradient at update {self.updates}: step skipped "
                          f"({self.skipped_updates} so far)", RuntimeWarning, stacklevel=2)
        metrics["skipped_updates"] = float(self.skipped_updates)
        self.updates += 1
        return metrics

    # ------------------------------------------------------------------------------------ acting
    def initial_state(self, n: int = 1) -> tuple[Latent, torch.Tensor]:
        return self.wm.rssm.initial(n, self.device), torch.zeros(n, self.action_dim, device=self.device)

    @torch.no_grad()
    def observe_step(self, obs: torch.Tensor, state: tuple[Latent, torch.Tensor], sample: bool = True
                     ) -> Latent:
        """Filter one observation (N, H, W, 3) uint8 (or (N, D) state vectors) given ``(previous latent,
        previous action)``: clean codes (the paper smooths the dynamics during training only), or with the
        smoothing noise where the model has it and ``behavior.act_smoothing`` asks for it (the authors' code)."""
        prev, prev_action = state
        obs_in = self.wm.obs_input(self.wm.embed(self.wm.prepare(obs.to(self.device))))
        smooth = None if self.cfg.behavior.act_smoothing else False  # None: the model's own smoothing setting
        return self.wm.rssm.obs_step(prev, prev_action, obs_in, sample=sample, smooth=smooth)

    @torch.no_grad()
    def act(self, obs: torch.Tensor, state: tuple[Latent, torch.Tensor] | None = None, explore: bool = False
            ) -> tuple[torch.Tensor, tuple[Latent, torch.Tensor], Latent]:
        """Mode action (paper: "the predicted mode action"; ``behavior.mode`` says how it is taken), plus
        N(0, expl_noise) noise when exploring;
        with ``behavior.collect = "sample"`` exploring draws from the actor instead (authors' and Dreamer's code).

        Returns the action in [-1, 1] (N, A), the recurrent state for the next call, and the latent.
        """
        state = self.initial_state(obs.shape[0]) if state is None else state
        latent = self.observe_step(obs, state, sample=explore)
        if explore and self.cfg.behavior.collect == "sample":
            action = self.actor(latent.feat()).sample()
        else:
            action = self.actor.mode(latent.feat(), self.cfg.behavior.mode)
        if explore and self.cfg.behavior.expl_noise:
            action = (action + self.cfg.behavior.expl_noise * torch.randn_like(action)).clamp(-1, 1)
        return action, (latent, action), latent
