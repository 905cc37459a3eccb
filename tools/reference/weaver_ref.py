"""PyTorch port of the reference WEAVER planner's inference path: the alternative `weaver-bench`
times ours against, in the same run.

The reference's own code (`arnavkj1995/WEAVER`) is not available here, so this is a port written
the way the reference is written (nn.Module per block under the reference's state-dict names,
`F.scaled_dot_product_attention`, the KV-cache write/read passes of `generate_latent_rollouts_cached`,
the candidates batched with the shared context broadcast, as `_run_new_chunk` does), from the
specification in `shared/reference/weaver-inference.md`. It adds none of our port's
optimisations (no prefix computed once at batch 1, no grouping, no fused kernels). Its fidelity is
checked, not assumed: `tools/reference/tests/test_fixtures.py` matches it against the golden
fixtures the reference produced (forward pass, cached and uncached rollouts, heads, advantages, best).

Modes:
- `check --fixture DIR`: compare against one fixture folder and print the errors;
- `serve --config YAML --weights FILE --threads T`: load the model once, then
  answer one JSON request per stdin line (`{"inputs": FILE, "horizon": h, "steps": S,
  "stagger": w}`; inputs in the fixtures' `inputs.safetensors` layout) with one JSON line
  `{"ms": wall ms of the decision, "cpu_ms": its process CPU time, "advantages": [...], "best": k}`
  (the ready line before the first request carries the process's `pid`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
import yaml
from safetensors.torch import load_file

# Hidden width of the world model's state/action MLPs (fixed in the reference, not a config key).
WM_MLP_HIDDEN = 512
NORM_EPS = 1e-6
VAE_LATENT_CHANNELS = 16
MIN_ROPE_GRID = 32
TEMPORAL_THETA = 10000.0
MAX_TEMPORAL_POSITIONS = 256


class Config:
    """The architecture keys of a reference `config.yaml`, resolved as the reference does."""

    def __init__(self, raw: dict, task_dim: int):
        m, ds = raw["model"], raw["dataset"]
        self.width = m["n_embed"]
        self.n_heads = m["n_heads"]
        self.head_dim = self.width // self.n_heads
        n_spatial = m.get("n_spatial", 1)
        if n_spatial != 1:
            raise ValueError("only n_spatial = 1 (one spatial + one temporal block per unit)")
        self.n_units = m["n_layers"] // (n_spatial + 1)
        self.n_encoder = m.get("sprint_encoder_blocks", 2)
        self.n_decoder = m.get("sprint_decoder_blocks", 2)
        self.ffn_hidden = int(8 / 3 * self.width)
        self.head_hidden = m["n_hidden"]
        self.views = list(ds["img_keys"])
        self.n_states = ds["n_states"]
        self.n_actions = ds["n_actions"]
        s = raw["im_encoder"]["spatial_size"]
        rows, cols = ds["image_size"][0] // 8 // s, ds["image_size"][1] // 8 // s
        self.patches = rows * cols
        self.features = VAE_LATENT_CHANNELS * s * s
        self.rope_grid = max(rows, cols, MIN_ROPE_GRID)
        self.n_history = raw["n_history"]
        self.n_memory = raw["n_memory_frames"]
        self.discount = m.get("discount_factor", 0.99)
        inf = raw.get("inference", {})
        self.schedule = inf.get("pyramid_schedule", "linear")
        self.power = inf.get("pyramid_schedule_power", 0.5)
        self.steepness = inf.get("pyramid_schedule_steepness", 5.0)
        self.center = inf.get("pyramid_schedule_center", 0.5)
        self.stagger = inf.get("pyramid_stagger_width", 1)
        self.val_steps = m.get("val_steps", 16)
        self.task_dim = task_dim

    @property
    def tokens_per_frame(self) -> int:
        return len(self.views) * self.patches + 3


# --- building blocks (nets.py) ---------------------------------------------------------------------


class MLP(nn.Module):
    def __init__(self, n_in: int, hidden: int, n_out: int):
        super().__init__()
        self.c_fc = nn.Linear(n_in, hidden)
        self.c_proj = nn.Linear(hidden, n_out)

    def forward(self, x):
        return self.c_proj(F.gelu(self.c_fc(x), approximate="tanh"))


def rotate_half(x):
    a, b = x.chunk(2, dim=-1)
    return torch.cat((-b, a), dim=-1)


def apply_rope(x, cos, sin, n_rotated: int):
    """x: (batch, heads, n, d_h); cos/sin: (n_rotated, d_h). The first n_rotated tokens turn."""
    if n_rotated == x.shape[-2]:
        return x * cos + rotate_half(x) * sin
    head, tail = x[..., :n_rotated, :], x[..., n_rotated:, :]
    return torch.cat((head * cos + rotate_half(head) * sin, tail), dim=-2)


class Attention(nn.Module):
    def __init__(self, width: int, n_heads: int):
        super().__init__()
        self.n_heads = n_heads
        self.head_dim = width // n_heads
        self.qkv_proj = nn.Linear(width, 3 * width, bias=False)
        self.out_proj = nn.Linear(width, width)
        self.q_norm = nn.RMSNorm(self.head_dim, eps=NORM_EPS)
        self.k_norm = nn.RMSNorm(self.head_dim, eps=NORM_EPS)

    def forward(self, x, cos, sin, n_rotated, causal, cache=None):
        """x: (batch, n, D). cache: None, ("write", store, n_prefix) or ("read", (k, v))."""
        bsz, n, d = x.shape
        qkv = self.qkv_proj(x).view(bsz, n, 3, self.n_heads, self.head_dim)
        q, k, v = qkv.permute(2, 0, 3, 1, 4)  # each (batch, heads, n, d_h)
        q = apply_rope(self.q_norm(q), cos, sin, n_rotated)
        k = apply_rope(self.k_norm(k), cos, sin, n_rotated)
        mask = None
        if cache is not None and cache[0] == "write":
            _, store, n_prefix = cache
            store.append((k[:, :, :n_prefix], v[:, :, :n_prefix]))
        elif cache is not None and cache[0] == "read":
            k_prefix, v_prefix = cache[1]
            n_prefix = k_prefix.shape[2]
            k = torch.cat((k_prefix, k), dim=2)
            v = torch.cat((v_prefix, v), dim=2)
            q_pos = torch.arange(n_prefix, n_prefix + n)
            mask = torch.arange(n_prefix + n)[None, :] <= q_pos[:, None]
            causal = False
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, is_causal=causal)
        return self.out_proj(y.transpose(1, 2).reshape(bsz, n, d))


class FFN(nn.Module):
    def __init__(self, width: int, hidden: int):
        super().__init__()
        self.c_fc = nn.Linear(width, 2 * hidden)
        self.c_proj = nn.Linear(hidden, width)

    def forward(self, x):
        a, b = self.c_fc(x).chunk(2, dim=-1)
        return self.c_proj(a * F.silu(b))


class STAttentionBlock(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        self.norm1 = nn.RMSNorm(cfg.width, eps=NORM_EPS)
        self.attn = Attention(cfg.width, cfg.n_heads)
        self.norm2 = nn.RMSNorm(cfg.width, eps=NORM_EPS)
        self.ffn = FFN(cfg.width, cfg.ffn_hidden)

    def forward(self, x, cos, sin, n_rotated, causal, cache=None):
        x = x + self.attn(self.norm1(x), cos, sin, n_rotated, causal, cache)
        return x + self.ffn(self.norm2(x))


class BlockCausalDynamics(nn.Module):
    """One spatial block (within each frame) then one temporal block (each token index, causal
    over frames)."""

    def __init__(self, cfg: Config):
        super().__init__()
        self.blocks = nn.ModuleList([STAttentionBlock(cfg), STAttentionBlock(cfg)])

    def forward(self, x, rope, cache=None):
        # x: (B, T, N, D)
        b, t, n, d = x.shape
        xs = self.blocks[0](x.reshape(b * t, n, d), rope.sp_cos, rope.sp_sin, rope.n_rotated, False)
        xt = xs.view(b, t, n, d).transpose(1, 2).reshape(b * n, t, d)
        xt = self.blocks[1](xt, rope.t_cos, rope.t_sin, t, True, cache)
        return xt.view(b, n, t, d).transpose(1, 2)


def sinusoid(tau, dim: int):
    """SinusoidalPosEmb of the raw flow time in [0, 1]: tau (...) → (..., dim)."""
    half = dim // 2
    omega = torch.exp(torch.arange(half, dtype=torch.float32) * (-math.log(10000.0) / (half - 1)))
    angle = tau[..., None] * omega
    return torch.cat((angle.sin(), angle.cos()), dim=-1)


class RopeTables:
    """cos/sin tables at full head width (rotate-half pairing), for one pass."""

    def __init__(self, cfg: Config, positions):
        dh = cfg.head_dim
        n = dh // 4
        hi = cfg.rope_grid / 2
        f = torch.linspace(1.0, hi, n, dtype=torch.float64) if n > 1 else torch.ones(1, dtype=torch.float64)
        ids = torch.arange(cfg.patches).repeat(len(cfg.views))  # both views share ids 0…P−1
        rho, kappa = (ids // cfg.rope_grid).double(), (ids % cfg.rope_grid).double()
        sp = torch.cat((rho[:, None] * f, kappa[:, None] * f), dim=-1).float()  # (K·P, d_h/2)
        self.sp_cos = torch.cat((sp.cos(), sp.cos()), dim=-1)
        self.sp_sin = torch.cat((sp.sin(), sp.sin()), dim=-1)
        self.n_rotated = len(cfg.views) * cfg.patches
        phi = TEMPORAL_THETA ** (-torch.arange(0, dh, 2, dtype=torch.float64) / dh)
        tp = (positions.double()[:, None] * phi).float()  # (T, d_h/2)
        self.t_cos = torch.cat((tp.cos(), tp.cos()), dim=-1)
        self.t_sin = torch.cat((tp.sin(), tp.sin()), dim=-1)


class InputProjector(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        for v in cfg.views:
            self.add_module(v, nn.Linear(cfg.features, cfg.width))
        self.states = MLP(cfg.n_states, WM_MLP_HIDDEN, cfg.width)
        self.actions = MLP(cfg.n_actions, WM_MLP_HIDDEN, cfg.width)


class FlowWM(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        self.cfg = cfg
        self.mask_token = nn.Parameter(torch.zeros(1, 1, cfg.width))  # training only
        self.self_attn_blocks = nn.ModuleList([BlockCausalDynamics(cfg) for _ in range(cfg.n_units)])
        self.fusion_proj = nn.Linear(2 * cfg.width, cfg.width)
        self.ln_f = nn.RMSNorm(cfg.width, eps=NORM_EPS)
        self.inp_prj = InputProjector(cfg)
        self.mem_inp_prj = InputProjector(cfg)
        self.out_prj = nn.Module()
        for v in cfg.views:
            self.out_prj.add_module(v, nn.Linear(cfg.width, cfg.features, bias=False))
        self.out_prj.states = nn.Linear(cfg.width, cfg.n_states, bias=False)

    def encode(self, prj, latents, states, actions, tau):
        """latents (B, T, K, P, F), states (B, T, n_s), actions (B, T, n_a), tau (B, T) →
        tokens (B, T, N, D): views' patches, state, action, time."""
        views = [getattr(prj, v)(latents[:, :, k]) for k, v in enumerate(self.cfg.views)]
        return torch.cat(
            views
            + [
                prj.states(states)[:, :, None],
                prj.actions(actions)[:, :, None],
                sinusoid(tau, self.cfg.width)[:, :, None],
            ],
            dim=2,
        )

    def encode_memory(self, latents, states):
        b, m = states.shape[:2]
        zeros = torch.zeros(b, m, self.cfg.n_actions)
        return self.encode(self.mem_inp_prj, latents, states, zeros, torch.ones(b, m))

    def trunk(self, x, positions, caches=None, mode=None, n_prefix=0):
        """x (B, T, N, D) → ln_f output (B, T, N, D), through the SPRINT encoder/middle/fusion/
        decoder units. mode "write" fills `caches` (one (k, v) per unit), "read" consumes it."""
        rope = RopeTables(self.cfg, positions)
        units = self.self_attn_blocks
        enc, dec = self.cfg.n_encoder, self.cfg.n_decoder

        def run(i, x):
            if mode == "write":
                return units[i](x, rope, ("write", caches, n_prefix))
            if mode == "read":
                return units[i](x, rope, ("read", caches[i]))
            return units[i](x, rope)

        for i in range(enc):
            x = run(i, x)
        x_enc = x
        for i in range(enc, len(units) - dec):
            x = run(i, x)
        x = self.fusion_proj(torch.cat((x_enc, x), dim=-1))
        for i in range(len(units) - dec, len(units)):
            x = run(i, x)
        return self.ln_f(x)

    def decode(self, y):
        """y (B, T, N, D) → velocities: latents (B, T, K, P, F), states (B, T, n_s)."""
        p = self.cfg.patches
        lat = [getattr(self.out_prj, v)(y[:, :, k * p : (k + 1) * p]) for k, v in enumerate(self.cfg.views)]
        return torch.stack(lat, dim=2), self.out_prj.states(y[:, :, len(self.cfg.views) * p])


class ScoreBlock(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        e, hid = cfg.width, cfg.head_hidden
        self.cfg = cfg
        self.inp_prj = nn.Module()
        for v in cfg.views:
            self.inp_prj.add_module(v, nn.Linear(cfg.features, e))
        self.inp_prj.states = MLP(cfg.n_states, hid, e)
        self.inp_prj.actions = MLP(cfg.n_actions, hid, e)
        self.inp_prj.task = MLP(cfg.task_dim, hid, e)
        self.out_prj = MLP((len(cfg.views) + 3) * e, hid, 1)

    def forward(self, latents, states, actions, task):
        """latents (B, T, K, P, F), states/actions (B, T, 8), task (B, task_dim) → (B, T)."""
        t = states.shape[1]
        views = [getattr(self.inp_prj, v)(latents[:, :, k]).mean(dim=2) for k, v in enumerate(self.cfg.views)]
        e_task = self.inp_prj.task(task)[:, None].expand(-1, t, -1)
        z = torch.cat(views + [self.inp_prj.states(states), self.inp_prj.actions(actions), e_task], dim=-1)
        return self.out_prj(z).squeeze(-1)


class Head(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        self.net = ScoreBlock(cfg)


class Weaver(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        self.cfg = cfg
        self.wm = FlowWM(cfg)
        self.rm = Head(cfg)
        self.critic = Head(cfg)


# --- sampler and planner (model.py, steer_pi_policy.py) --------------------------------------------


def schedule_matrix(cfg: Config, steps: int, stagger: int, horizon: int):
    """τ per (row, future frame): rows 0 … S + w·(h−1), fp32 as the reference builds it."""
    rows = steps + stagger * (horizon - 1) + 1
    m = torch.arange(rows, dtype=torch.float32)[:, None]
    i = torch.arange(horizon, dtype=torch.float32)[None, :]
    u = torch.clamp(1 - (m - stagger * i) / steps, 0, 1)
    kind = cfg.schedule
    if kind == "linear":
        return 1 - u
    if kind == "cosine":
        return torch.cos(u * math.pi / 2)
    if kind == "power":
        return (1 - u) ** cfg.power
    if kind == "sigmoid":
        k, c = cfg.steepness, cfg.center
        sig = lambda z: 1 / (1 + math.exp(-z))  # noqa: E731
        return 1 - (torch.sigmoid(k * (u - c)) - sig(-k * c)) / (sig(k * (1 - c)) - sig(-k * c))
    raise ValueError(f"unknown schedule {kind}")


def views_tensor(cfg: Config, d: dict, prefix: str):
    """Stack `<prefix>.<view>` (B, T, P, F) into (B, T, K, P, F)."""
    return torch.stack([d[f"{prefix}.{v}"] for v in cfg.views], dim=2)


def broadcast_context(cfg: Config, inp: dict):
    """The shared history broadcast to the B candidates (B = rows of candidate_actions):
    latents (B, n_h, K, P, F), states (B, n_h, n_s), and the actions of all n_h + h slots."""
    b = inp["candidate_actions"].shape[0]
    hist_lat = views_tensor(cfg, inp, "context").expand(b, -1, -1, -1, -1)
    hist_st = inp["context.states"].expand(b, -1, -1)
    actions = torch.cat((inp["history_actions"].expand(b, -1, -1), inp["candidate_actions"]), dim=1)
    return hist_lat, hist_st, actions


def forward_uncached(model: Weaver, mem, latents, states, actions, tau):
    """One network evaluation over memory + all main frames → velocities of the main frames."""
    wm, cfg = model.wm, model.cfg
    b, t = tau.shape
    x = torch.cat((mem.expand(b, -1, -1, -1), wm.encode(wm.inp_prj, latents, states, actions, tau)), dim=1)
    y = wm.trunk(x, torch.arange(cfg.n_memory + t))
    return wm.decode(y[:, cfg.n_memory :])


def rollout(model: Weaver, inp: dict, horizon: int, steps: int, stagger: int, cached: bool = True):
    """The flow sampler over h future frames for every candidate (B = rows of candidate_actions),
    context broadcast to B. Returns the sequence (B, n_h + h, …): history unchanged, future imagined."""
    wm, cfg = model.wm, model.cfg
    nh, nm = cfg.n_history, cfg.n_memory
    b = inp["candidate_actions"].shape[0]
    mem = wm.encode_memory(views_tensor(cfg, inp, "memory"), inp["memory.states"])
    hist_lat, hist_st, actions = broadcast_context(cfg, inp)
    fut_lat = views_tensor(cfg, inp, "noise")[:, nh : nh + horizon].clone()
    fut_st = inp["noise.states"][:, nh : nh + horizon].clone()
    sched = schedule_matrix(cfg, steps, stagger, horizon)
    caches: list = []
    for m in range(sched.shape[0] - 1):
        tau_fut = sched[m].expand(b, -1)
        if not cached:
            lat = torch.cat((hist_lat, fut_lat), dim=1)
            st = torch.cat((hist_st, fut_st), dim=1)
            tau = torch.cat((torch.ones(b, nh), tau_fut), dim=1)
            v_lat, v_st = forward_uncached(model, mem, lat, st, actions, tau)
            v_lat, v_st = v_lat[:, nh:], v_st[:, nh:]
        elif m == 0:
            # Write: the whole sequence; every unit keeps its temporal K/V of the prefix frames.
            lat = torch.cat((hist_lat, fut_lat), dim=1)
            st = torch.cat((hist_st, fut_st), dim=1)
            tau = torch.cat((torch.ones(b, nh), tau_fut), dim=1)
            x = torch.cat((mem.expand(b, -1, -1, -1), wm.encode(wm.inp_prj, lat, st, actions, tau)), dim=1)
            y = wm.trunk(x, torch.arange(nm + nh + horizon), caches, "write", nm + nh)
            v_lat, v_st = wm.decode(y[:, nm + nh :])
        else:
            # Read: only the future frames, attending to the cached prefix.
            x = wm.encode(wm.inp_prj, fut_lat, fut_st, actions[:, nh:], tau_fut)
            y = wm.trunk(x, torch.arange(nm + nh, nm + nh + horizon), caches, "read")
            v_lat, v_st = wm.decode(y)
        delta = sched[m + 1] - sched[m]  # (h,)
        active = delta != 0
        fut_lat = torch.where(active[None, :, None, None, None], fut_lat + v_lat * delta[None, :, None, None, None], fut_lat)
        fut_st = torch.where(active[None, :, None], fut_st + v_st * delta[None, :, None], fut_st)
    return torch.cat((hist_lat, fut_lat), dim=1), torch.cat((hist_st, fut_st), dim=1), actions


def score(model: Weaver, inp: dict, lat, st, actions, horizon: int):
    """Reward and critic on every frame, the discounted advantage and argmax (§6.2)."""
    cfg = model.cfg
    b = lat.shape[0]
    task = inp["task"].expand(b, -1)
    r = model.rm.net(lat, st, actions, task)
    v = model.critic.net(lat, st, actions, task)
    nh, g = cfg.n_history, cfg.discount
    adv = sum(g**i * r[:, nh - 1 + i] for i in range(horizon)) + g**horizon * v[:, nh + horizon - 1] - v[:, nh - 1]
    return r, v, adv, int(torch.argmax(adv))


def plan(model: Weaver, inp: dict, horizon: int, steps: int, stagger: int):
    lat, st, actions = rollout(model, inp, horizon, steps, stagger)
    return score(model, inp, lat, st, actions, horizon)


# --- loading ----------------------------------------------------------------------------------------


def task_dim_of(weights: dict) -> int:
    return weights["rm.net.inp_prj.task.c_fc.weight"].shape[1]


def load_model(config_path: str, weights_path: str) -> Weaver:
    with open(config_path) as fh:
        raw = yaml.safe_load(fh)
    weights = load_file(weights_path)
    model = Weaver(Config(raw, task_dim_of(weights))).eval()
    # The file may also hold buffers the reference recomputes (RoPE tables, ids).
    names = set(model.state_dict())
    model.load_state_dict({k: v for k, v in weights.items() if k in names}, strict=True)
    return model


# --- modes ------------------------------------------------------------------------------------------


def max_abs(lat, st, cfg: Config, exp: dict, prefix: str) -> float:
    """Largest |port − expected| over `<prefix>.<view>` and `<prefix>.states`."""
    return max(float((lat - views_tensor(cfg, exp, prefix)).abs().max()), float((st - exp[f"{prefix}.states"]).abs().max()))


def check(fixture: str) -> dict:
    """Errors of this port against one fixture folder (max abs per output)."""
    model = load_model(f"{fixture}/config.yaml", f"{fixture}/model.safetensors")
    cfg = model.cfg
    inp = load_file(f"{fixture}/inputs.safetensors")
    exp = load_file(f"{fixture}/expected.safetensors")
    with open(f"{fixture}/fixture.json") as fh:
        meta = json.load(fh)
    h = meta["horizon_frames"]
    # The fixtures ran the sampler at their config's own S and w.
    steps, stagger = cfg.val_steps, cfg.stagger
    nh = cfg.n_history
    err = {}
    with torch.inference_mode():
        # One evaluation on the noise draws at the fixture's flow times.
        hist_lat, hist_st, actions = broadcast_context(cfg, inp)
        lat = torch.cat((hist_lat, views_tensor(cfg, inp, "noise")[:, nh:]), dim=1)
        st = torch.cat((hist_st, inp["noise.states"][:, nh:]), dim=1)
        mem = model.wm.encode_memory(views_tensor(cfg, inp, "memory"), inp["memory.states"])
        v_lat, v_st = forward_uncached(model, mem, lat, st, actions, exp["forward.tau"])
        err["forward"] = max_abs(v_lat, v_st, cfg, exp, "forward")
        for name, cached in (("rollout", True), ("rollout_uncached", False)):
            r_lat, r_st, acts = rollout(model, inp, h, steps, stagger, cached)
            err[name] = max_abs(r_lat, r_st, cfg, exp, name)
            if cached:
                r, v, adv, best = score(model, inp, r_lat, r_st, acts, h)
        err["rewards"] = float((r - exp["rewards"]).abs().max())
        err["values"] = float((v - exp["values"]).abs().max())
        err["advantages"] = float((adv - exp["advantages"]).abs().max())
        err["best"] = best
        err["expected_best"] = int(exp["best"][0])
    return err


def serve(args) -> int:
    torch.set_num_threads(args.threads)
    model = load_model(args.config, args.weights)
    loaded: dict = {}
    # The pid lets the bench read this process's CPU time and wait for its threads to go idle.
    ready = {"ready": True, "torch": torch.__version__, "threads": torch.get_num_threads(), "pid": os.getpid()}
    print(json.dumps(ready), flush=True)
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        path = req["inputs"]
        if path not in loaded:
            loaded[path] = load_file(path)
        inp = loaded[path]
        with torch.inference_mode():
            t0, c0 = time.perf_counter(), time.process_time()
            _, _, adv, best = plan(model, inp, req["horizon"], req["steps"], req["stagger"])
            ms, cpu_ms = (time.perf_counter() - t0) * 1e3, (time.process_time() - c0) * 1e3
        print(json.dumps({"ms": ms, "cpu_ms": cpu_ms, "advantages": adv.tolist(), "best": best}), flush=True)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    c = sub.add_parser("check", help="compare against a fixture folder")
    c.add_argument("--fixture", required=True)
    s = sub.add_parser("serve", help="time decisions requested on stdin")
    s.add_argument("--config", required=True, help="reference config.yaml")
    s.add_argument("--weights", required=True, help="model.safetensors (reference names)")
    s.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    if args.mode == "check":
        print(json.dumps(check(args.fixture)))
        return 0
    return serve(args)


if __name__ == "__main__":
    sys.exit(main())
