//! The ONNX exporter: the mean-action map as an ONNX graph, written as protobuf by hand (an
//! ONNX `ModelProto` needs a dozen message types and two wire types; a protobuf crate and the
//! ONNX schema would be far larger than this file).
//!
//! The model: IR version [`IR_VERSION`], default-domain opset [`OPSET`] (Sub, Mul, Add, Clip
//! with min/max inputs, Gemm, Tanh, Relu: all unchanged since opset 13 and run by every
//! current runtime).
//!
//! ```text
//! input  obs    float32 [batch, obs_dim]   raw observation, layout in metadata "obs_layout"
//! x_n  = Clip(Mul(Sub(obs, norm_mean), norm_inv_std), -norm_clip, norm_clip)   (if normalised)
//! h_l  = act_l(Gemm(h_{l-1}, W_l, b_l))        W_l: [in, out], as the model file stores it
//! output action float32 [batch, 4]          mean action, unclipped
//! output rpm    float32 [batch, 4]          Add(Mul(Clip(action, -1, 1), rpm_gain), rpm_offset)
//! ```
//!
//! Metadata (`metadata_props`): `cppo_version`, `checkpoint`, `config_hash`, `scenario`,
//! `ctrl_hz`, `action_mode`, `obs_layout` (comma-separated names).
//! Unlike the Rust environment and the C code, a NaN action stays NaN in `rpm`.

use super::ExportModel;
use cppo_nets::Activation;

/// ONNX IR version written (IR 7 goes with opset 13).
pub const IR_VERSION: u64 = 7;
/// Opset of the default ONNX domain.
pub const OPSET: u64 = 13;
/// Input name.
pub const INPUT: &str = "obs";
/// Output names.
pub const OUTPUTS: [&str; 2] = ["action", "rpm"];

/// Protobuf writer: varints, length-delimited fields, fixed 32-bit floats.
#[derive(Default)]
struct Pb(Vec<u8>);

impl Pb {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    fn key(&mut self, field: u32, wire: u8) {
        self.varint((u64::from(field) << 3) | u64::from(wire));
    }
    fn int(&mut self, field: u32, v: i64) {
        self.key(field, 0);
        self.varint(v as u64);
    }
    fn bytes(&mut self, field: u32, b: &[u8]) {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
    }
    fn str(&mut self, field: u32, s: &str) {
        self.bytes(field, s.as_bytes());
    }
    fn msg(&mut self, field: u32, m: Pb) {
        self.bytes(field, &m.0);
    }
}

const FLOAT: i64 = 1;

/// TensorProto: float tensor with dims, raw little-endian data.
fn tensor(name: &str, dims: &[usize], data: &[f32]) -> Pb {
    debug_assert_eq!(dims.iter().product::<usize>(), data.len());
    let mut t = Pb::default();
    for &d in dims {
        t.int(1, d as i64);
    }
    t.int(2, FLOAT);
    t.str(8, name);
    let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    t.bytes(9, &raw);
    t
}

/// ValueInfoProto of a float tensor; `None` dims are the symbolic `batch`.
fn value_info(name: &str, dims: &[Option<usize>], doc: &str) -> Pb {
    let mut shape = Pb::default();
    for d in dims {
        let mut dim = Pb::default();
        match d {
            Some(n) => dim.int(1, *n as i64),
            None => dim.str(2, "batch"),
        }
        shape.msg(1, dim);
    }
    let mut tt = Pb::default();
    tt.int(1, FLOAT);
    tt.msg(2, shape);
    let mut ty = Pb::default();
    ty.msg(1, tt);
    let mut v = Pb::default();
    v.str(1, name);
    v.msg(2, ty);
    v.str(3, doc);
    v
}

fn node(op: &str, name: &str, inputs: &[&str], outputs: &[&str]) -> Pb {
    let mut n = Pb::default();
    for i in inputs {
        n.str(1, i);
    }
    for o in outputs {
        n.str(2, o);
    }
    n.str(3, name);
    n.str(4, op);
    n
}

fn meta(key: &str, value: &str) -> Pb {
    let mut e = Pb::default();
    e.str(1, key);
    e.str(2, value);
    e
}

/// The serialised `ModelProto`.
pub fn model_bytes(m: &ExportModel) -> Vec<u8> {
    let d = m.obs_dim();
    let mut g = Pb::default();
    let mut inits: Vec<Pb> = Vec::new();
    let mut nodes: Vec<Pb> = Vec::new();
    let mut x = INPUT.to_string();
    if let Some(n) = &m.norm {
        inits.push(tensor("norm_mean", &[d], &n.mean));
        inits.push(tensor("norm_mean_lo", &[d], &n.mean_lo));
        inits.push(tensor("norm_inv_std", &[d], &n.inv_std));
        inits.push(tensor("norm_clip_lo", &[], &[-n.clip]));
        inits.push(tensor("norm_clip_hi", &[], &[n.clip]));
        nodes.push(node(
            "Sub",
            "norm_sub",
            &[INPUT, "norm_mean"],
            &["obs_centred_hi"],
        ));
        nodes.push(node(
            "Sub",
            "norm_sub_lo",
            &["obs_centred_hi", "norm_mean_lo"],
            &["obs_centred"],
        ));
        nodes.push(node(
            "Mul",
            "norm_scale",
            &["obs_centred", "norm_inv_std"],
            &["obs_scaled"],
        ));
        nodes.push(node(
            "Clip",
            "norm_clip",
            &["obs_scaled", "norm_clip_lo", "norm_clip_hi"],
            &["obs_norm"],
        ));
        x = "obs_norm".into();
    }
    let last = m.layers.len() - 1;
    for (l, layer) in m.layers.iter().enumerate() {
        let (w, b) = (format!("layer{l}_weight"), format!("layer{l}_bias"));
        inits.push(tensor(&w, &[layer.n_in, layer.n_out], &layer.weight));
        inits.push(tensor(&b, &[layer.n_out], &layer.bias));
        let act_op = match layer.activation {
            Activation::Tanh => Some("Tanh"),
            Activation::Relu => Some("Relu"),
            Activation::Identity => None,
        };
        let out = if l == last {
            OUTPUTS[0].to_string()
        } else {
            format!("h{l}")
        };
        let z = if act_op.is_some() {
            format!("z{l}")
        } else {
            out.clone()
        };
        nodes.push(node(
            "Gemm",
            &format!("layer{l}_gemm"),
            &[&x, &w, &b],
            &[&z],
        ));
        if let Some(op) = act_op {
            nodes.push(node(op, &format!("layer{l}_act"), &[&z], &[&out]));
        }
        x = out;
    }
    inits.push(tensor("action_lo", &[], &[-1.0]));
    inits.push(tensor("action_hi", &[], &[1.0]));
    inits.push(tensor("rpm_gain", &[], &[m.rpm.gain as f32]));
    inits.push(tensor("rpm_offset", &[], &[m.rpm.offset as f32]));
    nodes.push(node(
        "Clip",
        "action_clip",
        &[OUTPUTS[0], "action_lo", "action_hi"],
        &["action_clipped"],
    ));
    nodes.push(node(
        "Mul",
        "rpm_scale",
        &["action_clipped", "rpm_gain"],
        &["rpm_delta"],
    ));
    nodes.push(node(
        "Add",
        "rpm_offset_add",
        &["rpm_delta", "rpm_offset"],
        &[OUTPUTS[1]],
    ));

    for n in nodes {
        g.msg(1, n);
    }
    g.str(2, "cppo_policy");
    for t in inits {
        g.msg(5, t);
    }
    g.str(
        10,
        &format!(
            "cppo mean-action policy. {}",
            m.provenance().join(". ").replace('\n', " ")
        ),
    );
    g.msg(
        11,
        value_info(
            INPUT,
            &[None, Some(d)],
            "raw observation (cppo simulator units), layout in metadata obs_layout",
        ),
    );
    g.msg(
        12,
        value_info(
            OUTPUTS[0],
            &[None, Some(cppo_env::ACT_DIM)],
            "mean action, unclipped",
        ),
    );
    g.msg(
        12,
        value_info(
            OUTPUTS[1],
            &[None, Some(cppo_env::ACT_DIM)],
            "rotor RPM: rpm_offset + rpm_gain * clip(action, -1, 1)",
        ),
    );

    let mut model = Pb::default();
    model.int(1, IR_VERSION as i64);
    model.str(2, "cppo");
    model.str(3, env!("CARGO_PKG_VERSION"));
    model.int(5, 1);
    model.str(
        6,
        "Mean action and rotor RPMs of a cppo policy; the observation normaliser is part of the graph.",
    );
    model.msg(7, g);
    let mut opset = Pb::default();
    opset.str(1, "");
    opset.int(2, OPSET as i64);
    model.msg(8, opset);
    for (k, v) in [
        ("cppo_version", env!("CARGO_PKG_VERSION").to_string()),
        ("checkpoint", m.checkpoint.clone()),
        ("config_hash", m.config_hash.clone()),
        ("scenario", m.cfg.env.scenario.name().to_string()),
        ("ctrl_hz", m.cfg.env.ctrl_hz.to_string()),
        ("action_mode", m.rpm.mode.to_string()),
        ("obs_layout", m.obs_layout.join(",")),
    ] {
        model.msg(14, meta(k, &v));
    }
    model.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn varints_encode_like_protobuf() {
        let mut p = Pb::default();
        p.varint(1);
        p.varint(300);
        p.varint(u64::MAX);
        assert_eq!(&p.0[..3], &[0x01, 0xac, 0x02]);
        assert_eq!(p.0.len(), 3 + 10);
        let mut k = Pb::default();
        k.int(1, 7);
        assert_eq!(k.0, vec![0x08, 0x07]);
        let mut s = Pb::default();
        s.str(2, "ab");
        assert_eq!(s.0, vec![0x12, 0x02, b'a', b'b']);
    }
}
