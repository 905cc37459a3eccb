//! Loading the fixture's `checkpoint.pt` through the converter (`weaver-checkpoint`) gives the same
//! model as `model.safetensors` (and, with EMA, as `ema.safetensors`), hence the same outputs.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;

use weaver_checkpoint::convert::{convert_file, ConvertOptions, OutDType};
use weaver_model::golden::Fixture;
use weaver_model::weights::TensorSet;
use weaver_model::{imagine_and_score, ModelConfig, WeaverModel, Workspace};

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/fixtures/weaver-tiny-steer")
}

fn from_checkpoint(ema: bool) -> WeaverModel {
    let conv = convert_file(
        &dir().join("checkpoint.pt"),
        &ConvertOptions {
            ema,
            dtype: OutDType::F32,
        },
    )
    .unwrap();
    let tensors = conv
        .tensors
        .iter()
        .map(|(n, t)| (n.clone(), t.shape.clone(), t.to_f32_vec().unwrap()));
    let set = TensorSet::from_f32_tensors(tensors).unwrap();
    let cfg = ModelConfig::from_yaml_file(dir().join("config.yaml")).unwrap();
    WeaverModel::from_tensor_set(cfg, set).unwrap()
}

#[test]
fn checkpoint_without_ema_is_the_same_model_with_the_same_outputs() {
    let fx = Fixture::load(&dir()).unwrap();
    let ckpt = from_checkpoint(false);
    assert_eq!(
        ckpt.model_id(),
        fx.model.model_id(),
        "model id over names, shapes and values"
    );

    let cancel = AtomicBool::new(false);
    let run = |m: &WeaverModel| {
        let mut ws = Workspace::new(m, fx.batch, fx.horizon);
        let s = imagine_and_score(
            m,
            &mut ws,
            &fx.plan_inputs(),
            &fx.noise(),
            &fx.settings(true),
            &cancel,
        )
        .unwrap();
        (
            s.best,
            ws.advantages().to_vec(),
            ws.rollout_latents().to_vec(),
        )
    };
    let (a, b) = (run(&ckpt), run(&fx.model));
    assert_eq!(a, b);
}

#[test]
fn checkpoint_with_ema_is_the_ema_safetensors_model() {
    let cfg = ModelConfig::from_yaml_file(dir().join("config.yaml")).unwrap();
    let ema_file = WeaverModel::load(cfg, dir().join("ema.safetensors")).unwrap();
    let ema_ckpt = from_checkpoint(true);
    assert_eq!(ema_ckpt.model_id(), ema_file.model_id());
    let fx = Fixture::load(&dir()).unwrap();
    assert_ne!(
        ema_ckpt.model_id(),
        fx.model.model_id(),
        "EMA weights differ on purpose"
    );
}
