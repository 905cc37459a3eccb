// WEAVER device kernels (NVRTC, CUDA C, no includes). Compiled twice at start: once with
// act_t = float (suffix _f32), once with act_t = bf16 bits (suffix _bf16). Whatever act_t is,
// every reduction, softmax, norm, RoPE rotation and the sampler state are f32.
//
// Layouts are the CPU port's (daemon model/forward.rs, blocks.rs, attention.rs): token rows
// ((b · frames + t) · N + token), qkv rows [q (D) | k (D) | v (D)], head i at channels
// i·d_h .. (i+1)·d_h, K/V cache [Tp · N][D] per unit (batch-1 prefix, shared by every candidate).

#define WV_INF __int_as_float(0x7f800000)
#define RMS_EPS 1e-6f
#define FULL_MASK 0xffffffffu

__device__ __forceinline__ float warp_sum(float v) {
    for (int o = 16; o > 0; o >>= 1) v += __shfl_xor_sync(FULL_MASK, v, o);
    return v;
}

__device__ __forceinline__ float warp_max(float v) {
    for (int o = 16; o > 0; o >>= 1) v = fmaxf(v, __shfl_xor_sync(FULL_MASK, v, o));
    return v;
}

// Sum over the block (blockDim.x a multiple of 32, ≤ 1024); every thread gets the total.
__device__ __forceinline__ float block_sum(float v) {
    __shared__ float part[32];
    __shared__ float total;
    const int lane = threadIdx.x & 31, warp = threadIdx.x >> 5;
    v = warp_sum(v);
    if (lane == 0) part[warp] = v;
    __syncthreads();
    if (warp == 0) {
        float s = lane < (int)(blockDim.x >> 5) ? part[lane] : 0.0f;
        s = warp_sum(s);
        if (lane == 0) total = s;
    }
    __syncthreads();
    return total;
}

// RMSNorm of one row per block: out[r] = x[r] / sqrt(mean(x[r]²) + eps) ⊙ w (torch nn.RMSNorm).
extern "C" __global__ void KNAME(rms_norm)(const float* __restrict__ x, long in_stride,
                                           act_t* __restrict__ out, long out_stride,
                                           const float* __restrict__ w, int d) {
    const float* xr = x + (long)blockIdx.x * in_stride;
    float s = 0.0f;
    for (int i = threadIdx.x; i < d; i += blockDim.x) {
        const float v = xr[i];
        s += v * v;
    }
    s = block_sum(s);
    const float inv = 1.0f / sqrtf(s / (float)d + RMS_EPS);
    for (int i = threadIdx.x; i < d; i += blockDim.x)
        st_act(out, (long)blockIdx.x * out_stride + i, xr[i] * inv * w[i]);
}

// QK-norm (shared d_h-wide weights) then rotate-half RoPE with the table row `trow`
// (trow < 0: unrotated), for one (row, head) per warp; v is cast through. Lane l holds the
// rotate-half pairs (j, j + half) for j = l and j = l + 32.
__device__ __forceinline__ void qk_norm_rope_head(const float* __restrict__ qkv, act_t* __restrict__ out,
                                                  act_t* __restrict__ kc, act_t* __restrict__ vc,
                                                  const float* __restrict__ qn, const float* __restrict__ kn,
                                                  const float* __restrict__ cos_t, const float* __restrict__ sin_t,
                                                  long r, int hd, int d, int dh, int trow) {
    const int lane = threadIdx.x & 31, half = dh >> 1;
    const float* src = qkv + r * 3L * d;
    for (int part = 0; part < 2; ++part) {
        const float* x = src + part * d + hd * dh;
        const float* g = part == 0 ? qn : kn;
        float lo[2], hi[2], s = 0.0f;
        for (int c = 0; c < 2; ++c) {
            const int j = lane + 32 * c;
            lo[c] = j < half ? x[j] : 0.0f;
            hi[c] = j < half ? x[j + half] : 0.0f;
            s += lo[c] * lo[c] + hi[c] * hi[c];
        }
        s = warp_sum(s);
        const float inv = 1.0f / sqrtf(s / (float)dh + RMS_EPS);
        for (int c = 0; c < 2; ++c) {
            const int j = lane + 32 * c;
            if (j >= half) continue;
            float a = lo[c] * inv * g[j], b = hi[c] * inv * g[j + half];
            if (trow >= 0) {
                const float co = cos_t[(long)trow * half + j], si = sin_t[(long)trow * half + j];
                const float ra = a * co - b * si, rb = b * co + a * si;
                a = ra;
                b = rb;
            }
            const long o = r * 3L * d + part * d + hd * dh;
            st_act(out, o + j, a);
            st_act(out, o + j + half, b);
            if (part == 1 && kc) {
                st_act(kc, r * d + hd * dh + j, a);
                st_act(kc, r * d + hd * dh + j + half, b);
            }
        }
    }
    const float* v = src + 2 * d + hd * dh;
    for (int j = lane; j < dh; j += 32) {
        st_act(out, r * 3L * d + 2 * d + hd * dh + j, v[j]);
        if (vc) st_act(vc, r * d + hd * dh + j, v[j]);
    }
}

// Spatial blocks: patch tokens (tok < patch_tokens) use table row tok mod P (both views share
// ids 0..P−1; the table itself reads id p on the reference's rope_grid-wide grid:
// (p / rope_grid, p mod rope_grid)); state, action and time tokens stay unrotated.
extern "C" __global__ void KNAME(qk_norm_rope_spatial)(const float* __restrict__ qkv, act_t* __restrict__ out,
                                                       const float* __restrict__ qn, const float* __restrict__ kn,
                                                       const float* __restrict__ cos_t, const float* __restrict__ sin_t,
                                                       long rows, int d, int dh, int heads, int tokens,
                                                       int patch_tokens, int patches) {
    const long gw = ((long)blockIdx.x * blockDim.x + threadIdx.x) >> 5;
    if (gw >= rows * heads) return;
    const long r = gw / heads;
    const int hd = (int)(gw % heads);
    const int tok = (int)(r % tokens);
    const int trow = tok < patch_tokens ? tok % patches : -1;
    qk_norm_rope_head(qkv, out, 0, 0, qn, kn, cos_t, sin_t, r, hd, d, dh, trow);
}

// Temporal blocks: every token rotated by its frame's position pos0 + local frame; with kc/vc
// non-null (the batch-1 prefix pass) K and V also land in the unit's cache slot.
extern "C" __global__ void KNAME(qk_norm_rope_temporal)(const float* __restrict__ qkv, act_t* __restrict__ out,
                                                        act_t* __restrict__ kc, act_t* __restrict__ vc,
                                                        const float* __restrict__ qn, const float* __restrict__ kn,
                                                        const float* __restrict__ cos_t, const float* __restrict__ sin_t,
                                                        long rows, int d, int dh, int heads, int tokens,
                                                        int frames, int pos0) {
    const long gw = ((long)blockIdx.x * blockDim.x + threadIdx.x) >> 5;
    if (gw >= rows * heads) return;
    const long r = gw / heads;
    const int hd = (int)(gw % heads);
    const int trow = pos0 + (int)((r / tokens) % frames);
    qk_norm_rope_head(qkv, out, kc, vc, qn, kn, cos_t, sin_t, r, hd, d, dh, trow);
}

// Spatial attention (no mask) within each frame: grid (ceil(N / 16), H, frames), 128 threads.
// 16 queries per block (4 per warp) against key/value tiles of 32 in shared memory; lane l scores
// key l of the tile, online softmax per query, lane l accumulates dims l, l+32, l+64, l+96.
// Dynamic shared memory: (16·d_h + 32·(d_h+1) + 32·d_h) floats.
extern "C" __global__ void KNAME(spatial_attention)(const act_t* __restrict__ qkv, act_t* __restrict__ att,
                                                    int tokens, int d, int dh, float scale) {
    extern __shared__ float smem[];
    const int ks_ld = dh + 1;  // odd row stride: lanes reading different keys hit different banks
    float* qs = smem;
    float* ks = qs + 16 * dh;
    float* vs = ks + 32 * ks_ld;
    const int f = blockIdx.z, hd = blockIdx.y, q0 = blockIdx.x * 16;
    const long row0 = (long)f * tokens;
    const long ld = 3L * d;
    const int warp = threadIdx.x >> 5, lane = threadIdx.x & 31;
    for (int i = threadIdx.x; i < 16 * dh; i += blockDim.x) {
        const int qi = i / dh, c = i % dh, q = q0 + qi;
        qs[i] = q < tokens ? ld_act(qkv, (row0 + q) * ld + hd * dh + c) : 0.0f;
    }
    float m[4], l[4], acc[4][4];
    for (int i = 0; i < 4; ++i) {
        m[i] = -WV_INF;
        l[i] = 0.0f;
        for (int c = 0; c < 4; ++c) acc[i][c] = 0.0f;
    }
    for (int kt = 0; kt < tokens; kt += 32) {
        __syncthreads();
        for (int i = threadIdx.x; i < 32 * dh; i += blockDim.x) {
            const int kj = i / dh, c = i % dh, kk = kt + kj;
            float kv = 0.0f, vv = 0.0f;
            if (kk < tokens) {
                kv = ld_act(qkv, (row0 + kk) * ld + d + hd * dh + c);
                vv = ld_act(qkv, (row0 + kk) * ld + 2 * d + hd * dh + c);
            }
            ks[kj * ks_ld + c] = kv;
            vs[kj * dh + c] = vv;
        }
        __syncthreads();
        const bool valid = kt + lane < tokens;
        for (int i = 0; i < 4; ++i) {
            const float* q = qs + (warp * 4 + i) * dh;
            float s = -WV_INF;
            if (valid) {
                s = 0.0f;
                for (int c = 0; c < dh; ++c) s += q[c] * ks[lane * ks_ld + c];
                s *= scale;
            }
            // Lane 0's key (kt < tokens) is always valid, so mn is finite.
            const float mn = fmaxf(m[i], warp_max(s));
            const float p = valid ? expf(s - mn) : 0.0f;
            const float corr = expf(m[i] - mn);
            l[i] = l[i] * corr + warp_sum(p);
            for (int c = 0; c < 4; ++c) acc[i][c] *= corr;
            for (int j = 0; j < 32; ++j) {
                const float pj = __shfl_sync(FULL_MASK, p, j);
                for (int c = 0; c < 4; ++c) {
                    const int dim = lane + 32 * c;
                    if (dim < dh) acc[i][c] += pj * vs[j * dh + dim];
                }
            }
            m[i] = mn;
        }
    }
    for (int i = 0; i < 4; ++i) {
        const int q = q0 + warp * 4 + i;
        if (q >= tokens) continue;
        for (int c = 0; c < 4; ++c) {
            const int dim = lane + 32 * c;
            if (dim < dh) st_act(att, (row0 + q) * d + hd * dh + dim, acc[i][c] / l[i]);
        }
    }
}

// Causal temporal attention, one warp per (sequence b, token, head, query frame t): the query
// sees the `cached` prefix frames from the cache, then pass frames 0..=t. Scores by warp
// reduction (lane l holds dims l, l+32, …), online softmax over the keys.
extern "C" __global__ void KNAME(temporal_attention)(const act_t* __restrict__ qkv, const act_t* __restrict__ kc,
                                                     const act_t* __restrict__ vc, act_t* __restrict__ att,
                                                     int batch, int frames, int tokens, int d, int dh,
                                                     int heads, int cached, float scale) {
    long gw = ((long)blockIdx.x * blockDim.x + threadIdx.x) >> 5;
    const int lane = threadIdx.x & 31;
    const int t = (int)(gw % frames);
    gw /= frames;
    const int hd = (int)(gw % heads);
    gw /= heads;
    const int tok = (int)(gw % tokens);
    const long b = gw / tokens;
    if (b >= batch) return;
    const long ld = 3L * d;
    const long row = (b * frames + t) * tokens + tok;
    float q[4], acc[4];
    for (int c = 0; c < 4; ++c) {
        const int dim = lane + 32 * c;
        q[c] = dim < dh ? ld_act(qkv, row * ld + hd * dh + dim) : 0.0f;
        acc[c] = 0.0f;
    }
    float m = -WV_INF, l = 0.0f;
    const int nk = cached + t + 1;
    for (int kk = 0; kk < nk; ++kk) {
        const act_t* kp;
        const act_t* vp;
        if (kk < cached) {
            const long cr = ((long)kk * tokens + tok) * d + hd * dh;
            kp = kc + cr;
            vp = vc + cr;
        } else {
            const long pr = ((b * frames + (kk - cached)) * tokens + tok) * ld + hd * dh;
            kp = qkv + pr + d;
            vp = qkv + pr + 2 * d;
        }
        float part = 0.0f;
        for (int c = 0; c < 4; ++c) {
            const int dim = lane + 32 * c;
            if (dim < dh) part += q[c] * ld_act(kp, dim);
        }
        const float s = warp_sum(part) * scale;
        const float mn = fmaxf(m, s);
        const float corr = expf(m - mn), p = expf(s - mn);
        l = l * corr + p;
        for (int c = 0; c < 4; ++c) {
            const int dim = lane + 32 * c;
            acc[c] = acc[c] * corr + (dim < dh ? p * ld_act(vp, dim) : 0.0f);
        }
        m = mn;
    }
    for (int c = 0; c < 4; ++c) {
        const int dim = lane + 32 * c;
        if (dim < dh) st_act(att, row * d + hd * dh + dim, acc[c] / l);
    }
}

// SwiGLU: gated[r][j] = a · SiLU(b), a = ffn[r][j], b = ffn[r][hidden + j] (second half gated).
extern "C" __global__ void KNAME(swiglu)(const float* __restrict__ ffn, act_t* __restrict__ gated,
                                         long rows, int hidden) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= rows * hidden) return;
    const long r = i / hidden;
    const int j = (int)(i % hidden);
    const float a = ffn[r * 2 * hidden + j], b = ffn[r * 2 * hidden + hidden + j];
    st_act(gated, i, a * (b / (1.0f + expf(-b))));
}

// GELU, tanh approximation (torch approximate='tanh'), f32 pre-activation → act_t.
extern "C" __global__ void KNAME(gelu_tanh)(const float* __restrict__ in, act_t* __restrict__ out, long n) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= n) return;
    const float x = in[i];
    st_act(out, i, 0.5f * x * (1.0f + tanhf(0.7978846f * (x + 0.044715f * x * x * x))));
}

// Parameter-free time token of each frame: [sin(τ·ω_j) | cos(τ·ω_j)], ω_j = exp(−j·step),
// step = ln(10⁴)/(D/2 − 1) computed by the host in f64 and rounded to f32 (as the CPU port).
extern "C" __global__ void KNAME(time_token)(float* __restrict__ x, const float* __restrict__ tau,
                                             int frames, int tokens, int d, float step) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    const int half = d / 2;
    if (i >= (long)frames * half) return;
    const long f = i / half;
    const int j = (int)(i % half);
    const float arg = tau[f] * expf((float)j * -step);
    const long o = (f * tokens + tokens - 1) * d;
    x[o + j] = sinf(arg);
    x[o + half + j] = cosf(arg);
}

// Stage the batch-1 prefix: ctx = [memory frames | history frames]; memory actions are zero,
// every prefix frame has τ = 1.
extern "C" __global__ void KNAME(stage_prefix)(const float* __restrict__ ctx_lat, const float* __restrict__ ctx_state,
                                               const float* __restrict__ hist_actions, act_t* __restrict__ st_lat,
                                               act_t* __restrict__ st_state, act_t* __restrict__ st_action,
                                               float* __restrict__ st_tau, int tp, int n_mem, int kpf, int ns, int na) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    if (i < (long)tp * kpf) st_act(st_lat, i, ctx_lat[i]);
    if (i < (long)tp * ns) st_act(st_state, i, ctx_state[i]);
    if (i < (long)tp * na) {
        const int f = (int)(i / na), a = (int)(i % na);
        st_act(st_action, i, f < n_mem ? 0.0f : hist_actions[(f - n_mem) * na + a]);
    }
    if (i < tp) st_tau[i] = 1.0f;
}

// Stage the future frames of every candidate for schedule row *step: pass frame b·h + i takes
// the rollout's frame n_h + i of candidate b, that candidate's action i, τ = schedule[step][i].
extern "C" __global__ void KNAME(stage_future)(const float* __restrict__ roll_lat, const float* __restrict__ roll_state,
                                               const float* __restrict__ cand_actions, const float* __restrict__ schedule,
                                               const unsigned* __restrict__ step, act_t* __restrict__ st_lat,
                                               act_t* __restrict__ st_state, act_t* __restrict__ st_action,
                                               float* __restrict__ st_tau, int batch, int h, int n_hist,
                                               int kpf, int ns, int na) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    const long frames = (long)batch * h;
    const int t = n_hist + h;
    if (i < frames * kpf) {
        const long fi = i / kpf, e = i % kpf;
        const long rf = (fi / h) * t + n_hist + fi % h;
        st_act(st_lat, i, roll_lat[rf * kpf + e]);
    }
    if (i < frames * ns) {
        const long fi = i / ns, e = i % ns;
        const long rf = (fi / h) * t + n_hist + fi % h;
        st_act(st_state, i, roll_state[rf * ns + e]);
    }
    if (i < frames * na) st_act(st_action, i, cand_actions[i]);
    if (i < frames) st_tau[i] = schedule[(long)(*step) * h + i % h];
}

// Masked Euler step of row *step → *step + 1: future frame i of every candidate moves by
// v·(τ' − τ) only where τ' ≠ τ (latents then states, the CPU's order of the same products).
extern "C" __global__ void KNAME(euler)(float* __restrict__ roll_lat, float* __restrict__ roll_state,
                                        const float* __restrict__ vel_lat, const float* __restrict__ vel_state,
                                        const float* __restrict__ schedule, const unsigned* __restrict__ step,
                                        int batch, int h, int n_hist, int kpf, int ns) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    const long frames = (long)batch * h;
    const int t = n_hist + h;
    const long m = *step;
    long fi, e;
    bool lat = i < frames * kpf;
    if (lat) {
        fi = i / kpf;
        e = i % kpf;
    } else {
        const long j = i - frames * kpf;
        if (j >= frames * ns) return;
        fi = j / ns;
        e = j % ns;
    }
    const int fr = (int)(fi % h);
    const float tau = schedule[m * h + fr], next = schedule[(m + 1) * h + fr];
    if (tau == next) return;
    const float dt = next - tau;
    const long rf = (fi / h) * t + n_hist + fr;
    if (lat)
        roll_lat[rf * kpf + e] += vel_lat[fi * kpf + e] * dt;
    else
        roll_state[rf * ns + e] += vel_state[fi * ns + e] * dt;
}

// The graph's schedule-row counter.
extern "C" __global__ void KNAME(step_reset)(unsigned* step) { *step = 0u; }
extern "C" __global__ void KNAME(step_advance)(unsigned* step) { *step += 1u; }

// Fusion input: [x_enc | x] per row, cast to act_t.
extern "C" __global__ void KNAME(fusion_concat)(const float* __restrict__ x_enc, const float* __restrict__ x,
                                                act_t* __restrict__ out, long rows, int d) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= rows * 2 * d) return;
    const long r = i / (2 * d);
    const int c = (int)(i % (2 * d));
    st_act(out, i, c < d ? x_enc[r * d + c] : x[r * d + c - d]);
}

// Head inputs for bt = B·T scored frames: per-view patch means (sum, then × 1/P, as the CPU),
// states, actions ([history actions | candidate b's actions]) and the task vector, cast to act_t.
extern "C" __global__ void KNAME(pool_patches)(const float* __restrict__ roll_lat, const float* __restrict__ roll_state,
                                               const float* __restrict__ hist_actions, const float* __restrict__ cand_actions,
                                               const float* __restrict__ task, act_t* __restrict__ pool,
                                               act_t* __restrict__ head_state, act_t* __restrict__ head_action,
                                               act_t* __restrict__ head_task, int bt, int t, int n_hist, int h,
                                               int views, int patches, int features, int ns, int na, int task_dim) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    const long kf = (long)views * features;
    if (i < bt * kf) {
        const long fr = i / kf;
        const int v = (int)((i / features) % views), j = (int)(i % features);
        const float* src = roll_lat + fr * kf * patches + (long)v * patches * features + j;
        float s = 0.0f;
        for (int p = 0; p < patches; ++p) s += src[(long)p * features];
        st_act(pool, i, s * (1.0f / (float)patches));
    }
    if (i < (long)bt * ns) st_act(head_state, i, roll_state[i]);
    if (i < (long)bt * na) {
        const long fr = i / na;
        const int a = (int)(i % na), b = (int)(fr / t), tf = (int)(fr % t);
        st_act(head_action, i, tf < n_hist ? hist_actions[tf * na + a] : cand_actions[((long)b * h + tf - n_hist) * na + a]);
    }
    if (i < task_dim) st_act(head_task, i, task[i]);
}

// z = [view parts | state part | action part | task embedding (same for every row)], cast.
extern "C" __global__ void KNAME(head_concat)(const float* __restrict__ z_f32, const float* __restrict__ task_e,
                                              act_t* __restrict__ z, int bt, int zw, int e, int task_off) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    if (i >= (long)bt * zw) return;
    const int c = (int)(i % zw);
    st_act(z, i, (c >= task_off && c < task_off + e) ? task_e[c - task_off] : z_f32[i]);
}

// The reference planner's advantage (doc §6.2), in f64 as the CPU:
// A = Σ_{i<h} γ^i r[n_h − 1 + i] + γ^h V[T − 1] − V[n_h − 1].
extern "C" __global__ void KNAME(advantage)(const float* __restrict__ rewards, const float* __restrict__ values,
                                            float* __restrict__ adv, int batch, int t, int n_hist, int h,
                                            double gamma) {
    const int b = threadIdx.x;
    if (b >= batch) return;
    double acc = 0.0, g = 1.0;
    for (int i = 0; i < h; ++i) {
        acc += g * (double)rewards[b * t + n_hist - 1 + i];
        g *= gamma;
    }
    adv[b] = (float)(acc + g * (double)values[b * t + t - 1] - (double)values[b * t + n_hist - 1]);
}

// Sampler state at the start of a decision: for every candidate b, the n_h history slots are the
// context's history frames (ctx = [memory | history]), the h future slots its noise x₀.
extern "C" __global__ void KNAME(init_rollout)(const float* __restrict__ ctx_lat, const float* __restrict__ ctx_state,
                                               const float* __restrict__ noise_lat, const float* __restrict__ noise_state,
                                               float* __restrict__ roll_lat, float* __restrict__ roll_state,
                                               int batch, int h, int n_hist, int n_mem, int kpf, int ns) {
    const long i = (long)blockIdx.x * blockDim.x + threadIdx.x;
    const int t = n_hist + h;
    if (i < (long)batch * t * kpf) {
        const long b = i / ((long)t * kpf), rem = i % ((long)t * kpf);
        const int f = (int)(rem / kpf);
        const long e = rem % kpf;
        roll_lat[i] = f < n_hist ? ctx_lat[(long)(n_mem + f) * kpf + e] : noise_lat[(b * h + f - n_hist) * kpf + e];
    }
    if (i < (long)batch * t * ns) {
        const long b = i / ((long)t * ns), rem = i % ((long)t * ns);
        const int f = (int)(rem / ns);
        const long e = rem % ns;
        roll_state[i] = f < n_hist ? ctx_state[(long)(n_mem + f) * ns + e] : noise_state[(b * h + f - n_hist) * ns + e];
    }
}
