"""Seed-batched learners: the gradient steps of S seeds of one method, run as one stacked step.

Why: a multi-seed experiment trains the same networks on S independent streams. Run as S processes,
every layer is S small kernels; stacked, every layer is one batched kernel over the S seeds' weights,
and the frozen base encodes and decodes all S seeds' rows in one call. On a GPU that is where the
factor is (the kernels of one seed are far too small to fill it); on a 1-thread CPU the work is the
same FLOPs and only the per-op overhead is shared (docs/performance.md has the measured ratio).

What stays per seed, so that a batched seed is distributed exactly like a separately run seed:
- the agent itself (`DSRLAgent`, `ResidualAgent`, `PolicyDecoratorAgent`): its networks, optimisers,
  temperature, generator and checkpoint.
  A stacked step stacks the S agents' parameters (`torch.stack`, differentiable), runs the networks
  through `torch.func.vmap(functional_call(...))`, and the backward of the sum of the S losses gives
  every agent's own parameters exactly its own loss's gradient. Each agent's own optimiser then steps
  (Adam is elementwise, gradient clipping is per seed), so acting, `state_dict` and `load_agent` work
  unchanged and a batched seed's checkpoint is a single run's.
- every random draw: taken from the seed's own generator, with the shapes and in the order the
  agent's `update` draws them, before the step (vmap cannot draw per-seed streams).
- replay, sampling RNG, episode seeds, logs: the adaptation loop's, one per seed (adapt.py).
How close to a single run: every number of the step is the same maths; vmap's batched kernels round
some products differently in the last bits (a strided robot-row `F.linear` in GATv2, ~1e-7 relative),
so a batched step equals S single steps to ~1e-6 absolute, not bit for bit, and two runs drift apart
as any two float orders do (tests/test_seed_batch.py states the tolerances). A seed's numbers do not
depend on which other seeds share its step (each slice of a batched kernel is computed alone), which
is what makes a resumed batched run exact when its seeds stopped at different points.

`SeedGroup` runs the S seeds' adaptation loops as threads that take turns (one holds the turn at a
time, so one core is used, as by one run) and turns their gradient steps into rounds: a seed that
needs a gradient step hands over its minibatch and waits; when every seed still training waits, one
stacked step serves them all. A seed in warm-up, in its paired base episode or between episodes just
runs while the others wait; a seed that finished leaves the group, and the rest go on without it.
"""

from __future__ import annotations

import copy
import threading
from collections.abc import Callable, Sequence
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.func import functional_call, vmap
from torch.utils._pytree import tree_flatten, tree_map

from socnav_mj.algos.dsrl import BASE_COND, NEXT_BASE_COND, DSRLAgent
from socnav_mj.algos.replay import Batch
from socnav_mj.algos.residual import BASE_ACTION, ResidualAgent, compose
from socnav_mj.algos.sac_core import polyak_update
from socnav_mj.nets import GaussianActor, TwinQ
from socnav_mj.nets.gatv2 import DenseGATv2Conv
from socnav_mj.nets.noise import randn

__all__ = ["STACKED_METHODS", "SeedGroup", "StackedDSRL", "StackedResidual", "StackedUpdate",
           "stackable"]

#: methods whose gradient step has a stacked form here
STACKED_METHODS = ("dsrl", "residual", "policy_decorator")


def stackable(method: str, config: Any) -> None:
    """Raise ValueError unless `method` with `config` has a stacked gradient step."""
    if method not in STACKED_METHODS:
        raise ValueError(f"--batch-seeds stacks the gradient steps of {', '.join(STACKED_METHODS)}; "
                         f"{method} has no stacked step (run its seeds without --batch-seeds)")
    if getattr(config, "update_order", "algorithm1") != "algorithm1":
        raise ValueError("--batch-seeds stacks DSRL's Algorithm-1 step; update_order = "
                         f"{config.update_order!r} is not stacked")


# ---------------------------------------------------------------------------------------------------------
# S modules of one architecture as one vmapped function
# ---------------------------------------------------------------------------------------------------------
def _sample(actor: GaussianActor, obs: dict[str, Tensor], noise: Tensor) -> tuple[Tensor, Tensor]:
    # the N(0, 1) draws are taken from each seed's generator before the step: vmap cannot draw
    return actor.sample(obs, noise=noise)


def _features(net: TwinQ, obs: dict[str, Tensor]) -> tuple[Tensor, Tensor]:
    return net.features(obs)


def _q_from_features(net: TwinQ, feats: tuple[Tensor, Tensor], action: Tensor) -> tuple[Tensor, Tensor]:
    # vmap hands the two features over as two tensors even when they are one (shared encoder)
    return net.q_from_features((feats[0], feats[0]) if net.encoder2 is None else feats, action)


def _block_diagonal(layer: DenseGATv2Conv, dtype: torch.dtype) -> Tensor:
    """`DenseGATv2Conv._att_block_diagonal`'s matrix, built on every call: the layer caches it by
    storage pointer, which a vmapped `att` does not have."""
    h, c = layer.heads, layer.out_dim
    eye_h = torch.eye(h, dtype=dtype, device=layer.att.device)
    return (layer.att[0].unsqueeze(-1) * eye_h.unsqueeze(1)).reshape(h * c, h)


class _Method(nn.Module):
    """`fn(net, *args)` as a module call, so that `functional_call` can run any method of `net`."""

    def __init__(self, net: nn.Module, fn: Callable[..., Any]) -> None:
        super().__init__()
        self.net, self.fn = net, fn

    def forward(self, *args: Any) -> Any:
        return self.fn(self.net, *args)


class _Stack:
    """One architecture of S modules, run on inputs stacked on dim 0 with the S modules' parameters
    stacked per call. The template is a parameter-less copy (on the meta device) that only lends its
    code to `functional_call`."""

    def __init__(self, like: nn.Module) -> None:
        if any(True for _ in like.buffers()):
            raise TypeError(f"{type(like).__name__} has buffers; only parameters are stacked")
        template = copy.deepcopy(like).to("meta")
        for m in template.modules():
            if isinstance(m, DenseGATv2Conv):
                m._att_block_diagonal = _block_diagonal.__get__(m)  # type: ignore[method-assign]
        self.template = template
        self.names = [n for n, _ in like.named_parameters()]
        self._calls: dict[Callable[..., Any], Callable[..., Any]] = {}

    def params(self, modules: Sequence[nn.Module], grad: bool = False) -> dict[str, Tensor]:
        """name -> (S, ...) stacked parameters; with `grad`, differentiable into every module's own
        parameters (their .grad), else detached."""
        per = [dict(m.named_parameters()) for m in modules]
        with torch.set_grad_enabled(grad and torch.is_grad_enabled()):
            return {n: torch.stack([p[n] for p in per]) for n in self.names}

    def __call__(self, fn: Callable[..., Any], params: dict[str, Tensor], *args: Any) -> Any:
        """vmap of `fn(module_s, *args_s)` over the S seeds (dim 0 of `params` and of every arg)."""
        call = self._calls.get(fn)
        if call is None:
            wrapper = _Method(self.template, fn)

            def one(p: dict[str, Tensor], *a: Any) -> Any:
                return functional_call(wrapper, {f"net.{k}": v for k, v in p.items()}, a)

            call = self._calls[fn] = _seed_vmap(one)
        return call(params, *args)


def _forward(net: nn.Module, *args: Any) -> Any:
    return net(*args)


def _step(optims: Sequence[torch.optim.Optimizer], losses: Tensor, modules: Sequence[nn.Module],
          max_grad_norm: float | None) -> None:
    """`SACCore._step` for S seeds: one backward of the S losses (S,) (each seed's parameters get
    its own loss's gradient), then every seed's own clipping and optimiser step."""
    for optim in optims:
        optim.zero_grad(set_to_none=True)
    losses.sum().backward()
    for optim, module in zip(optims, modules, strict=True):
        if max_grad_norm is not None:
            nn.utils.clip_grad_norm_(module.parameters(), max_grad_norm)
        optim.step()


def _seed_vmap(fn: Callable[..., Any]) -> Callable[..., Any]:
    """vmap of `fn` over the seeds (dim 0 of every tensor argument). One seed is computed as the
    first of two (the second a detached copy, its outputs dropped): vmap over a single slice picks
    other kernels than over several, and a seed's numbers must not depend on how many seeds share
    its step (the last seed still training steps alone)."""
    batched = vmap(fn)

    def call(*args: Any) -> Any:
        leaves = [t for t in tree_flatten(args)[0] if isinstance(t, Tensor)]
        if leaves[0].shape[0] != 1:
            return batched(*args)
        out = batched(*tree_map(lambda t: torch.cat([t, t.detach()]) if isinstance(t, Tensor) else t,
                                args))
        return tree_map(lambda t: t[:1], out)

    return call


_mse = _seed_vmap(F.mse_loss)  # F.mse_loss per seed: (S, B), (S, B) -> (S,)


def _over_seeds(fn: Callable[..., Tensor], *args: Any) -> Tensor:
    """The frozen base's `fn` on every seed's rows (args stacked on dim 0, tensors or obs dicts):
    one call over all S x rows on an accelerator (it fills it), one call per seed on the CPU, where
    the S-fold activations outgrow the cache (measured: the element-wise ops of one 3 x 768-row DDIM
    decode cost 1.4-3x those of three 768-row ones)."""
    n = tree_flatten(args)[0][0].shape[0]
    if tree_flatten(args)[0][0].device.type == "cpu":
        return torch.stack([fn(*tree_map(lambda t, i=i: t[i], args)) for i in range(n)])
    out = fn(*tree_map(lambda t: t.flatten(0, 1), args))
    return out.view(n, -1, *out.shape[1:])


def _stack_obs(obs: Sequence[dict[str, Tensor]], device: torch.device) -> dict[str, Tensor]:
    return {k: torch.stack([o[k] for o in obs]).to(device, non_blocking=True) for k in obs[0]}


# ---------------------------------------------------------------------------------------------------------
# DSRL
# ---------------------------------------------------------------------------------------------------------
class StackedDSRL:
    """`DSRLAgent.update` (Algorithm-1 order) for S agents of one config and one base at once.

    Built from one agent (the architecture); `update(agents, batches)` then takes any S >= 1 agents
    of that architecture (the group's seeds still training) and their minibatches.
    """

    def __init__(self, like: DSRLAgent) -> None:
        stackable("dsrl", like.cfg)
        self.cfg = like.cfg
        self.actor, self.q_a, self.q_w = _Stack(like.actor), _Stack(like.q_a), _Stack(like.q_w)

    def _draws(self, agent: DSRLAgent, b: int, actor_due: bool) -> list[Tensor | None]:
        """The N(0, 1) draws of one `DSRLAgent.update`, from its generator, in its order and shapes:
        w' ~ pi^w(s') (B, W), the distillation noise (K, B, W), the actor rows of the distillation
        (n, W) and the actor step's sample (B, W) (None where the step draws none)."""
        cfg, gen, dim = self.cfg, agent.generator, agent.noise_dim
        n_actor = round(cfg.distill_actor_fraction * b)
        return [randn((b, dim), gen), randn((cfg.distill_steps, b, dim), gen),
                randn((n_actor, dim), gen) if n_actor and cfg.distill_steps else None,
                randn((b, dim), gen) if actor_due else None]

    def update(self, agents: Sequence[DSRLAgent], batches: Sequence[Batch]) -> list[dict[str, float]]:
        """One gradient step of every agent on its own minibatch; returns each one's diagnostics."""
        cfg, base, dev = self.cfg, agents[0].base, agents[0].device
        if any(a.cfg != cfg or a.base_checksum != agents[0].base_checksum or a.device != dev
               for a in agents):  # one base (by its weights): it decodes every seed's rows
            raise ValueError("a stacked step needs agents of one config, one base and one device")
        cores = [a.core for a in agents]
        b, k, s_n = int(batches[0].reward.shape[0]), cfg.distill_steps, len(agents)
        actor_due = [c.n_updates >= cfg.actor_starts and c.n_updates % cfg.actor_delay == 0
                     for c in cores]
        draws = [self._draws(a, b, due) for a, due in zip(agents, actor_due, strict=True)]
        e_next, w_dist, e_rows, e_pi = (
            torch.stack([d[i] for d in draws if d[i] is not None]).to(dev, non_blocking=True)
            if any(d[i] is not None for d in draws) else None for i in range(4))
        s, s2 = _stack_obs([x.obs for x in batches], dev), _stack_obs([x.next_obs for x in batches], dev)
        a, r, d = (torch.stack([getattr(x, f) for x in batches]).to(dev, non_blocking=True)
                   for f in ("action", "reward", "terminated"))
        extras = _stack_obs([x.extras for x in batches], dev) if batches[0].extras else {}
        alpha = torch.stack([c.alpha for c in cores])  # (S,) the values before this step's update
        actors, q_as, q_ws = [x.actor for x in agents], [x.q_a for x in agents], [x.q_w for x in agents]
        max_norm = cores[0].max_grad_norm

        # decode_all: a' = pi_dp(s', w'), w' ~ pi^w(s'), and the K distillation actions, one decode
        with torch.no_grad():
            p_actor = self.actor.params(actors)
            w_next, logp_next = self.actor(_sample, p_actor, s2, e_next)  # (S, B, W), (S, B)
            w = w_dist.clamp(-cfg.noise_bound, cfg.noise_bound) if cfg.clip_distill_noise else w_dist
            if e_rows is not None:  # (S, K, B, W): the first n rows' actor samples in every step k
                n = e_rows.shape[1]
                w[:, :, :n] = self.actor(_sample, p_actor,
                                         {key: v[:, :n] for key, v in s.items()}, e_rows)[0].unsqueeze(1)
            if BASE_COND in extras:
                cond = torch.cat([extras[NEXT_BASE_COND], extras[BASE_COND]], dim=1)  # (S, 2B, C)
            else:
                both = {key: torch.cat([s2[key], s[key]], dim=1) for key in s}
                cond = _over_seeds(base.encode, both)  # (S, 2B, C)
            rows = torch.cat([cond[:, :b], cond[:, b:].repeat(1, k, 1)], dim=1)  # (S, (1+K)B, C)
            noise = torch.cat([w_next, w.reshape(s_n, k * b, -1)], dim=1)
            act = _over_seeds(base.decode, rows, noise)  # (S, (1+K)B, A)
            a_next, a_dist = act[:, :b], act[:, b:].view(s_n, k, b, -1)

            # y = r + gamma (1 - d) (min_i Qbar^A_i(s', a') - alpha log pi^w(w'|s'))
            p_target = self.q_a.params([c.critic_target for c in cores])
            next_v = torch.min(*self.q_a(_forward, p_target, s2, a_next)) - alpha[:, None] * logp_next
            y = r + cfg.gamma * (1.0 - d) * next_v  # (S, B)

        # Q^A_i(s, a) -> y
        q1, q2 = self.q_a(_forward, self.q_a.params(q_as, grad=True), s, a)  # (S, B) each
        critic_loss = 0.5 * (_mse(q1, y) + _mse(q2, y))  # (S,)
        _step([c.critic_optim for c in cores], critic_loss, q_as, max_norm)

        # Q^w_i(s, w) -> min_i Q^A_i(s, pi_dp(s, w))
        noise_critic_loss = torch.zeros(s_n, device=dev)
        if k:
            with torch.no_grad():
                p_qa = self.q_a.params(q_as)  # after this step's Q^A update
                feats_a = self.q_a(_features, p_qa, s)
        for i in range(k):
            with torch.no_grad():
                z = torch.min(*self.q_a(_q_from_features, p_qa, feats_a, a_dist[:, i]))  # (S, B)
            p1, p2 = self.q_w(_forward, self.q_w.params(q_ws, grad=True), s, w[:, i])
            noise_critic_loss = 0.5 * (_mse(p1, z) + _mse(p2, z))
            _step([x.q_w_optim for x in agents], noise_critic_loss, q_ws, max_norm)

        info: dict[str, Tensor] = {"critic_loss": critic_loss, "noise_critic_loss": noise_critic_loss.detach(),
                                   "alpha": alpha, "q_mean": (0.5 * (q1 + q2)).mean(-1)}
        # max E[min_i Q^w_i(s, w_pi) - alpha log pi^w(w_pi|s)] for the seeds whose actor steps now
        due = [i for i, x in enumerate(actor_due) if x]
        actor_info: dict[str, Tensor] = {}
        if due:
            sub = (lambda t: t) if len(due) == s_n else (lambda t: t[due])
            s_due = {key: sub(v) for key, v in s.items()}
            w_pi, log_pi = self.actor(_sample, self.actor.params([actors[i] for i in due], grad=True),
                                      s_due, e_pi)  # (S', B, W), (S', B)
            with torch.no_grad():
                p_qw = self.q_w.params([q_ws[i] for i in due])  # after the distillation; frozen
                feats_w = self.q_w(_features, p_qw, s_due)
            pq = torch.min(*self.q_w(_q_from_features, p_qw, feats_w, w_pi))  # grads only via w_pi
            actor_loss = (sub(alpha)[:, None] * log_pi - pq).mean(-1)
            _step([cores[i].actor_optim for i in due], actor_loss, [actors[i] for i in due], max_norm)
            alpha_loss = torch.stack([cores[i].update_temperature(log_pi[j]) for j, i in enumerate(due)])
            actor_info = {"actor_loss": actor_loss, "alpha_loss": alpha_loss, "entropy": -log_pi.mean(-1)}
        for agent in agents:
            polyak_update(agent.core.critic_target, agent.q_a, cfg.tau)
            agent.core.n_updates += 1
        return _per_seed(info, actor_info, due, s_n)


def _per_seed(info: dict[str, Tensor], actor_info: dict[str, Tensor], due: list[int],
              n: int) -> list[dict[str, float]]:
    """(S,) diagnostics -> one float dict per seed, with one device-to-host copy for all of them;
    the actor's entries only for the seeds whose actor stepped."""
    keys = list(info) + list(actor_info)
    flat = torch.cat([v.detach().reshape(-1) for v in [*info.values(), *actor_info.values()]]).tolist()
    out: list[dict[str, float]] = [{} for _ in range(n)]
    pos = 0
    for key in keys:
        seeds = range(n) if key in info else due
        for i in seeds:
            out[i][key] = flat[pos]
            pos += 1
    return out


# ---------------------------------------------------------------------------------------------------------
# residual RL and Policy Decorator (one update: SACCore.update with ResidualAgent's hooks)
# ---------------------------------------------------------------------------------------------------------
class StackedResidual:
    """`ResidualAgent.update` (= `SACCore.update` in SB3's order with the residual hooks) for S agents
    of one config and one base; Policy Decorator's update is the same (its gate acts only while
    collecting data)."""

    def __init__(self, like: ResidualAgent) -> None:
        self.cfg = like.cfg
        self.actor, self.critic = _Stack(like.actor), _Stack(like.critic)

    @staticmethod
    def _draws(agent: ResidualAgent, b: int) -> list[Tensor]:
        """The N(0, 1) draws of one update, from its generator, in its order and shapes: the actor's
        sample at s (B, A), then the TD target's base noise w' (B, W) and residual at s' (B, A)."""
        gen = agent.generator
        return [randn((b, agent.action_dim), gen), randn((b, agent.noise_dim), gen),
                randn((b, agent.action_dim), gen)]

    def update(self, agents: Sequence[ResidualAgent], batches: Sequence[Batch]) -> list[dict[str, float]]:
        """One gradient step of every agent on its own minibatch; returns each one's diagnostics."""
        cfg, base, dev = self.cfg, agents[0].base, agents[0].device
        if any(a.cfg != cfg or a.base_checksum != agents[0].base_checksum or a.device != dev
               for a in agents):
            raise ValueError("a stacked step needs agents of one config, one base and one device")
        cores = [a.core for a in agents]
        b, s_n = int(batches[0].reward.shape[0]), len(agents)
        draws = [self._draws(a, b) for a in agents]
        e_pi, w_next, e_next = (torch.stack([d[i] for d in draws]).to(dev, non_blocking=True)
                                for i in range(3))
        s, s2 = _stack_obs([x.obs for x in batches], dev), _stack_obs([x.next_obs for x in batches], dev)
        a, r, d = (torch.stack([getattr(x, f) for x in batches]).to(dev, non_blocking=True)
                   for f in ("action", "reward", "terminated"))
        extras = _stack_obs([x.extras for x in batches], dev)
        actors, critics = [x.actor for x in agents], [x.critic for x in agents]
        max_norm = cores[0].max_grad_norm

        # 1.-2. the actor's sample at s (its graph kept for step 5), then the temperature
        a_pi, log_pi = self.actor(_sample, self.actor.params(actors, grad=True), s, e_pi)
        alpha_loss = torch.stack([c.update_temperature(log_pi[i]) for i, c in enumerate(cores)])
        alpha = torch.stack([c.alpha for c in cores])  # (S,) after the step, as in SACCore

        # 3. y = r + gamma (1 - d) [min_j Qbar_j(s', a') - alpha log pi(r'|s')],
        #    a' = clip(a_base(s') + s_res r'), a fresh base sample at s'
        with torch.no_grad():
            cond = extras[NEXT_BASE_COND] if NEXT_BASE_COND in extras else _over_seeds(base.encode, s2)
            a_base_next = _over_seeds(base.decode, cond, w_next)  # (S, B, A)
            res, logp_next = self.actor(_sample, self.actor.params(actors), s2, e_next)
            next_a = compose(a_base_next, cfg.residual_scale * res)
            p_target = self.critic.params([c.critic_target for c in cores])
            next_v = torch.min(*self.critic(_forward, p_target, s2, next_a)) - alpha[:, None] * logp_next
            y = r + cfg.gamma * (1.0 - d) * next_v  # (S, B)

        # 4. critics
        q1, q2 = self.critic(_forward, self.critic.params(critics, grad=True), s, a)  # (S, B) each
        critic_loss = 0.5 * (_mse(q1, y) + _mse(q2, y))
        _step([c.critic_optim for c in cores], critic_loss, critics, max_norm)

        # 5. actor, through clip(a_base(s) + s_res a_pi) with a_base(s) as stored; critic frozen
        with torch.no_grad():
            p_critic = self.critic.params(critics)  # after the critic step
            feats = self.critic(_features, p_critic, s)
        policy_a = compose(extras[BASE_ACTION], cfg.residual_scale * a_pi)
        pq = torch.min(*self.critic(_q_from_features, p_critic, feats, policy_a))
        actor_loss = (alpha[:, None] * log_pi - pq).mean(-1)
        _step([c.actor_optim for c in cores], actor_loss, actors, max_norm)

        # 6. target critics
        for agent in agents:
            polyak_update(agent.core.critic_target, agent.critic, agent.core.tau)
            agent.core.n_updates += 1
        info = {"critic_loss": critic_loss, "actor_loss": actor_loss, "alpha_loss": alpha_loss,
                "alpha": alpha, "q_mean": (0.5 * (q1 + q2)).mean(-1), "entropy": -log_pi.mean(-1)}
        return _per_seed(info, {}, [], s_n)


class StackedUpdate:
    """The stacked step of the agents' method, built from the first agents it is given."""

    def __init__(self) -> None:
        self._impl: StackedDSRL | StackedResidual | None = None

    def __call__(self, agents: Sequence[Any], batches: Sequence[Batch]) -> list[dict[str, float]]:
        if self._impl is None:
            if isinstance(agents[0], DSRLAgent):
                self._impl = StackedDSRL(agents[0])
            elif isinstance(agents[0], ResidualAgent):  # Policy Decorator too
                self._impl = StackedResidual(agents[0])
            else:
                raise TypeError(f"no stacked step for {type(agents[0]).__name__}")
        return self._impl.update(agents, batches)


# ---------------------------------------------------------------------------------------------------------
# S adaptation loops taking turns, their gradient steps in rounds
# ---------------------------------------------------------------------------------------------------------
UpdateFn = Callable[[Any, Batch], dict[str, float]]


class SeedGroup:
    """Runs one job per seed in its own thread, one thread at a time, and serves their gradient
    steps in rounds of one `stacked_update(agents, batches)` (module docstring).

    A job is `job(update)` where `update(agent, batch)` is its seed's gradient step: it returns that
    seed's diagnostics once a round with every seed still running has been computed. Only the thread
    holding the turn runs; it gives the turn up only while it waits for a round.
    """

    def __init__(self, stacked_update: Callable[[Sequence[Any], Sequence[Batch]], list[dict[str, float]]]
                 ) -> None:
        self.stacked_update = stacked_update
        self.rounds = 0  # stacked steps computed
        self._turn = threading.Condition()
        self._running: set[int] = set()
        self._waiting: dict[int, tuple[Any, Batch]] = {}
        self._done: dict[int, dict[str, float]] = {}
        self._failed: BaseException | None = None

    def run(self, jobs: dict[int, Callable[[UpdateFn], Any]]) -> dict[int, Any]:
        """Every job's result by seed, once all have ended; the first seed's error (by seed) is
        raised after all threads ended (a failed stacked step fails every waiting seed)."""
        results: dict[int, Any] = {}
        errors: dict[int, BaseException] = {}
        self._running = set(jobs)

        def main(seed: int, job: Callable[[UpdateFn], Any]) -> None:
            with self._turn:
                try:
                    results[seed] = job(lambda agent, batch: self._update(seed, agent, batch))
                except BaseException as e:  # noqa: BLE001 - re-raised by run() in the caller's thread
                    errors[seed] = e
                finally:
                    self._running.discard(seed)
                    try:
                        self._round_if_all_wait()
                    except BaseException as e:  # noqa: BLE001
                        errors.setdefault(seed, e)

        threads = [threading.Thread(target=main, args=item, name=f"seed-{item[0]}", daemon=True)
                   for item in jobs.items()]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        if errors:
            raise errors[min(errors)]
        return results

    def _update(self, seed: int, agent: Any, batch: Batch) -> dict[str, float]:
        self._waiting[seed] = (agent, batch)
        self._round_if_all_wait()
        while seed not in self._done:
            if self._failed is not None:
                raise RuntimeError("the stacked gradient step failed") from self._failed
            self._turn.wait()
        return self._done.pop(seed)

    def _round_if_all_wait(self) -> None:
        if not self._waiting or len(self._waiting) != len(self._running):
            return
        seeds = sorted(self._waiting)
        try:
            infos = self.stacked_update([self._waiting[s][0] for s in seeds],
                                        [self._waiting[s][1] for s in seeds])
        except BaseException as e:
            self._failed = e
            raise
        finally:
            self._waiting.clear()
            self._turn.notify_all()
        self._done.update(zip(seeds, infos, strict=True))
        self.rounds += 1
