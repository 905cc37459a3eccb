mod common;

use weaver_checkpoint::{DType, TorchArchive};

#[test]
fn smoke() {
    let mut ar = TorchArchive::open(common::adapter_pth()).unwrap();
    let sd = ar.state_dict(&[]).unwrap();
    for (n, t) in &sd {
        println!("{n} {:?} {:?}", t.shape, t.dtype);
    }
    let mut ck =
        TorchArchive::open(common::fixture("weaver-tiny-steer").join("checkpoint.pt")).unwrap();
    let sd = ck.state_dict(&["model"]).unwrap();
    println!("{}", sd.len());
    let ema = ck.tensor_list(&["ema", "shadow_params"]).unwrap();
    println!("{} {:?}", ema.len(), ck.root().get("step"));
    assert_eq!(sd[0].1.dtype, DType::F32);
}
