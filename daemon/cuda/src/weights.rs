//! Every weight tensor the device path uploads, by reference state-dict name, with its shape and
//! device type: GEMM matrices in the run's precision, biases and norm weights always f32 (norms
//! and epilogues run in f32, as under the reference's autocast).

use crate::buffers::DType;
use crate::dims::{ModelDims, Precision, WM_MLP_HIDDEN};

/// What a tensor is used as on the device.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WeightRole {
    /// A Linear weight (out, in), an operand of a GEMM.
    Matrix,
    /// A bias or a norm weight, read in f32 by an epilogue or a kernel.
    Vector,
}

/// One uploaded tensor.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WeightSpec {
    /// Reference state-dict name.
    pub name: String,
    /// Shape as the reference stores it ((out, in) for Linear weights).
    pub shape: Vec<usize>,
    /// Matrix or vector.
    pub role: WeightRole,
}

impl WeightSpec {
    /// Element count.
    pub fn elems(&self) -> usize {
        self.shape.iter().product()
    }
    /// Device type in `precision`.
    pub fn dtype(&self, precision: Precision) -> DType {
        match (self.role, precision) {
            (WeightRole::Matrix, Precision::Bf16) => DType::Bf16,
            _ => DType::F32,
        }
    }
}

struct List(Vec<WeightSpec>);

impl List {
    fn mat(&mut self, name: String, out: usize, inp: usize) {
        self.0.push(WeightSpec {
            name,
            shape: vec![out, inp],
            role: WeightRole::Matrix,
        });
    }
    fn vec(&mut self, name: String, n: usize) {
        self.0.push(WeightSpec {
            name,
            shape: vec![n],
            role: WeightRole::Vector,
        });
    }
    fn linear(&mut self, prefix: &str, out: usize, inp: usize, bias: bool) {
        self.mat(format!("{prefix}.weight"), out, inp);
        if bias {
            self.vec(format!("{prefix}.bias"), out);
        }
    }
    /// Reference `nets.MLP`: c_fc (hidden, in) + bias, c_proj (out, hidden) + bias.
    fn mlp(&mut self, prefix: &str, inp: usize, hidden: usize, out: usize) {
        self.linear(&format!("{prefix}.c_fc"), hidden, inp, true);
        self.linear(&format!("{prefix}.c_proj"), out, hidden, true);
    }
}

/// Camera view names in token order are the caller's; the plan names views `view{k}` unless
/// given. The released model's are `wrist_left`, `exterior_1_left`.
pub fn weight_specs(d: &ModelDims, view_names: &[&str]) -> Vec<WeightSpec> {
    let view = |k: usize| -> String {
        view_names
            .get(k)
            .map_or_else(|| format!("view{k}"), |s| s.to_string())
    };
    let (dm, hid, dh) = (d.width, d.ffn_hidden, d.head_dim);
    let mut l = List(Vec::new());
    for u in 0..d.units {
        for j in 0..2 {
            let p = format!("wm.self_attn_blocks.{u}.blocks.{j}");
            l.vec(format!("{p}.norm1.weight"), dm);
            l.mat(format!("{p}.attn.qkv_proj.weight"), 3 * dm, dm);
            l.vec(format!("{p}.attn.q_norm.weight"), dh);
            l.vec(format!("{p}.attn.k_norm.weight"), dh);
            l.linear(&format!("{p}.attn.out_proj"), dm, dm, true);
            l.vec(format!("{p}.norm2.weight"), dm);
            l.linear(&format!("{p}.ffn.c_fc"), 2 * hid, dm, true);
            l.linear(&format!("{p}.ffn.c_proj"), dm, hid, true);
        }
    }
    l.linear("wm.fusion_proj", dm, 2 * dm, true);
    l.vec("wm.ln_f.weight".into(), dm);
    let sets: &[&str] = if d.n_memory > 0 {
        &["wm.inp_prj", "wm.mem_inp_prj"]
    } else {
        &["wm.inp_prj"]
    };
    for set in sets {
        for k in 0..d.views {
            l.linear(&format!("{set}.{}", view(k)), dm, d.features, true);
        }
        l.mlp(&format!("{set}.states"), d.n_states, WM_MLP_HIDDEN, dm);
        l.mlp(&format!("{set}.actions"), d.n_actions, WM_MLP_HIDDEN, dm);
    }
    for k in 0..d.views {
        l.linear(&format!("wm.out_prj.{}", view(k)), d.features, dm, false);
    }
    l.linear("wm.out_prj.states", d.n_states, dm, false);
    let (e, hh) = (d.head_embed, d.head_hidden);
    for head in ["rm", "critic"] {
        for k in 0..d.views {
            l.linear(
                &format!("{head}.net.inp_prj.{}", view(k)),
                e,
                d.features,
                true,
            );
        }
        l.mlp(&format!("{head}.net.inp_prj.states"), d.n_states, hh, e);
        l.mlp(&format!("{head}.net.inp_prj.actions"), d.n_actions, hh, e);
        l.mlp(&format!("{head}.net.inp_prj.task"), d.task_dim, hh, e);
        l.mlp(&format!("{head}.net.out_prj"), (d.views + 3) * e, hh, 1);
    }
    l.0
}
