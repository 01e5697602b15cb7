//! The shipped policies loaded into PyTorch with `load_state_dict(strict=True)` into modules
//! built from the names `common::nn::weights` documents (issue 20), run there and in the
//! project on the same random inputs: action mean and estimate equal within 1e-5.
//!
//! Needs python3 with `torch safetensors`; without them the test says it skipped, unless
//! `PPL_REQUIRE_TORCH=1`. `.ci/run` does not install torch (a 3 GB download with its CUDA
//! libraries), so in CI this check skips and says so; run it where torch is installed.

use common::layout::NUM_JOINTS;
use common::nn::{PolicyNetworks, PolicyWorkspace};
use std::path::Path;

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../ops/check_torch_load.py");

#[test]
fn shipped_policies_load_into_pytorch_by_their_documented_names() {
    if !integration::python_modules_available(
        "torch, safetensors",
        "PPL_REQUIRE_TORCH",
        "pip install torch safetensors",
    ) {
        return;
    }
    let dir = std::env::temp_dir().join(format!("ppl-torch-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for model in ["flat-walker", "crawl-two-core"] {
        let path = root.join("models").join(model).join("policy.safetensors");
        let bytes = std::fs::read(&path).expect("shipped policy");
        let policy = PolicyNetworks::from_safetensors(&bytes).expect("policy loads");
        let inputs = integration::PolicyInputs::random(16, 5);
        let batch = inputs.batch;
        let mut workspace = PolicyWorkspace::new(&policy, batch);
        let output = policy.forward(
            &inputs.history,
            &inputs.proprio,
            &inputs.command,
            batch,
            &mut workspace,
        );
        let case = serde_json::json!({
            "inputs": inputs.to_json(),
            "expected": {
                "action_mean": integration::json_rows(output.action_mean, NUM_JOINTS),
                "estimate": integration::json_rows(output.estimate, common::layout::ESTIMATE_DIM),
            },
            "tolerance": 1e-5,
        });
        let case_path = dir.join(format!("{model}.json"));
        std::fs::write(&case_path, case.to_string()).expect("write the case");
        let (report, success) = integration::run_python_check(SCRIPT, &[&path, &case_path]);
        eprintln!("{model}: {report}");
        assert!(
            success,
            "{model}: PyTorch and the project differ by more than 1e-5: {report}"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
