//! `launch export`: a trained policy's networks as safetensors, for
//! PyTorch and numpy users.
//!
//! Each network is three fully connected layers, stored as PyTorch's
//! `nn.Linear` stores them, so `load_state_dict` takes them as they are:
//!
//! | tensor | shape | |
//! |---|---|---|
//! | `{net}.l1.weight` | `[hidden, inputs]` | `y = x W^T + b`, then ReLU |
//! | `{net}.l1.bias` | `[hidden]` | |
//! | `{net}.l2.weight` | `[hidden, hidden]` | then ReLU |
//! | `{net}.l2.bias` | `[hidden]` | |
//! | `{net}.l3.weight` | `[outputs, hidden]` | then tanh for `actor`, nothing for `critic` and `q` |
//! | `{net}.l3.bias` | `[outputs]` | |
//!
//! `{net}` is `actor` (TD3: the encoded observation in, the action in
//! `[-1, 1]^2` out), `critic` (TD3, where the policy file carries one:
//! the observation and the action in, Q out) or `q` (DQN: the
//! observation in, one Q value per action of the grid out). All tensors
//! are float32. The file's metadata holds `format` (1), `kind` (`td3` or
//! `dqn`), `activations` per network, and `header`: the policy's header
//! as JSON (the observation encoding, the DQN's action grid, where it was
//! trained).

use anyhow::Context;
use clap::ValueEnum;
use common::nets::{PlainMlp, PolicyKind};
use planner_proc::learned::Policy;
use safetensors::tensor::{Dtype, TensorView};
use std::collections::HashMap;
use std::path::PathBuf;

/// The layout version in the file's metadata.
pub const FORMAT: &str = "1";

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Which {
    Td3,
    Dqn,
}

/// Export a trained policy's networks as safetensors (PyTorch `nn.Linear`
/// layout: weight `[out, in]`, bias `[out]`).
#[derive(Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub weights: super::bench::WeightsArgs,
    /// Which policy of the weights.
    #[arg(long, value_enum, default_value_t = Which::Td3)]
    pub policy: Which,
    /// The safetensors file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// The tensors of one network: name, shape, little-endian f32 bytes.
fn tensors(net: &str, mlp: &PlainMlp) -> Vec<(String, Vec<usize>, Vec<u8>)> {
    let mut out = Vec::new();
    for (k, layer) in mlp.layers.iter().enumerate() {
        let (i, o) = (layer.inputs, layer.outputs);
        // Stored `[in, out]` (x W); PyTorch's is `[out, in]`.
        let mut w = Vec::with_capacity(4 * i * o);
        for r in 0..o {
            for c in 0..i {
                w.extend_from_slice(&layer.w[c * o + r].to_le_bytes());
            }
        }
        let b: Vec<u8> = layer.b.iter().flat_map(|x| x.to_le_bytes()).collect();
        out.push((format!("{net}.l{}.weight", k + 1), vec![o, i], w));
        out.push((format!("{net}.l{}.bias", k + 1), vec![o], b));
    }
    out
}

/// The policy's networks as safetensors bytes.
pub fn to_safetensors(policy: &Policy) -> anyhow::Result<Vec<u8>> {
    let nets = policy.networks();
    let all: Vec<_> = nets.iter().flat_map(|(n, m)| tensors(n, m)).collect();
    let views = all
        .iter()
        .map(|(name, shape, bytes)| {
            Ok((
                name.clone(),
                TensorView::new(Dtype::F32, shape.clone(), bytes)?,
            ))
        })
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()?;
    let activations: Vec<String> = nets
        .iter()
        .map(|(n, m)| {
            let last = if m.tanh { "tanh" } else { "none" };
            format!("{n}=relu,relu,{last}")
        })
        .collect();
    let kind = policy.kind().as_str();
    let meta = HashMap::from([
        ("format".to_string(), FORMAT.to_string()),
        ("kind".to_string(), kind.to_string()),
        ("activations".to_string(), activations.join(";")),
        ("header".to_string(), serde_json::to_string(&policy.header)?),
    ]);
    Ok(safetensors::serialize(views, Some(meta))?)
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let kind = match args.policy {
        Which::Td3 => PolicyKind::Td3,
        Which::Dqn => PolicyKind::Dqn,
    };
    let policy = args.weights.load(kind)?;
    let bytes = to_safetensors(&policy)?;
    super::write_atomic(&args.out, &bytes)
        .with_context(|| format!("writing {}", args.out.display()))?;
    for (net, m) in policy.networks() {
        let dims: Vec<String> = std::iter::once(m.layers[0].inputs)
            .chain(m.layers.iter().map(|l| l.outputs))
            .map(|d| d.to_string())
            .collect();
        eprintln!("{net}: {}", dims.join(" -> "));
    }
    eprintln!("wrote {}", args.out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use safetensors::SafeTensors;

    /// The exported tensors, multiplied out by hand in PyTorch's layout,
    /// give the policy's own outputs.
    #[test]
    fn the_exported_actor_computes_the_policys_actions() {
        let policy = Policy::from_bytes(super::super::bench::shipped(PolicyKind::Td3)).unwrap();
        let bytes = to_safetensors(&policy).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let get = |name: &str| {
            let t = st.tensor(name).unwrap();
            assert_eq!(t.dtype(), Dtype::F32);
            let v: Vec<f32> = t
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect();
            (t.shape().to_vec(), v)
        };
        let d = policy.header.obs_dim;
        let state: Vec<f32> = (0..d).map(|i| ((i * 7 % 11) as f32 / 11.0) - 0.3).collect();
        let mut x = state.clone();
        for l in 1..=3 {
            let (ws, w) = get(&format!("actor.l{l}.weight"));
            let (bs, b) = get(&format!("actor.l{l}.bias"));
            assert_eq!((ws[1], bs[0]), (x.len(), ws[0]));
            x = (0..ws[0])
                .map(|o| {
                    let y = b[o] + (0..ws[1]).map(|i| w[o * ws[1] + i] * x[i]).sum::<f32>();
                    if l < 3 { y.max(0.0) } else { y.tanh() }
                })
                .collect();
        }
        let want = policy.outputs(&state, 1);
        assert!(
            x.iter().zip(&want).all(|(a, b)| (a - b).abs() < 1e-5),
            "{x:?} {want:?}"
        );
        let (_, meta) = SafeTensors::read_metadata(&bytes).unwrap();
        let meta = meta.metadata().as_ref().unwrap();
        assert_eq!(meta["kind"], "td3");
        assert!(meta["activations"].starts_with("actor=relu,relu,tanh"));
        let header: common::nets::PolicyHeader = serde_json::from_str(&meta["header"]).unwrap();
        assert_eq!(header, policy.header);
    }

    #[test]
    fn the_dqn_exports_its_q_network() {
        let policy = Policy::from_bytes(super::super::bench::shipped(PolicyKind::Dqn)).unwrap();
        let bytes = to_safetensors(&policy).unwrap();
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let grid = policy.header.actions.unwrap();
        assert_eq!(
            st.tensor("q.l3.weight").unwrap().shape()[0],
            grid.n_v * grid.n_w
        );
        assert!(st.tensor("actor.l1.weight").is_err());
    }
}
