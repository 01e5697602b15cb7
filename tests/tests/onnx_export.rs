//! The ONNX export (issue 20) run by onnxruntime against the project's own inference: both
//! shipped policies, with and without an observation normaliser and mirror canonicalization,
//! on the same random inputs;
//! action mean, estimate and joint targets equal within 1e-5.
//!
//! Needs python3 with `onnxruntime numpy`; without them the test says it skipped, unless
//! `PPL_REQUIRE_ONNXRUNTIME=1` (set by `.ci/run`, which installs them).

use common::layout::{NUM_JOINTS, PROPRIO_DIM};
use common::nn::{PolicyNetworks, PolicyWorkspace, ProprioNormalizer};
use common::proprioception::{joint_targets, ACTION_CLIP};
use learner::onnx::{policy_to_onnx, OnnxExportInfo};
use std::path::Path;

const SCRIPT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../ops/check_onnx.py");

/// Exports `policy`, runs it in onnxruntime and in the project on one random batch, and
/// returns the script's report.
fn compare(policy: &PolicyNetworks, dir: &Path, name: &str) -> serde_json::Value {
    let robot = actor_worker::sim::RobotDescription::go2();
    let default_pose = robot.default_joint_pos_rad();
    let info = OnnxExportInfo {
        default_joint_pos_rad: default_pose,
        policy_version: 7,
        run_id: "00000000000000ab".to_owned(),
    };
    let model = dir.join(format!("{name}.onnx"));
    std::fs::write(&model, policy_to_onnx(policy, &info)).expect("write the model");
    let inputs = integration::PolicyInputs::random(16, 3);
    let batch = inputs.batch;
    let mut workspace = PolicyWorkspace::new(policy, batch);
    let output = policy.forward(
        &inputs.history,
        &inputs.proprio,
        &inputs.command,
        batch,
        &mut workspace,
    );
    let action_mean = output.action_mean.to_vec();
    let estimate = output.estimate.to_vec();
    let targets: Vec<f32> = action_mean
        .chunks(NUM_JOINTS)
        .flat_map(|action| joint_targets(&default_pose, action, ACTION_CLIP).1)
        .collect();
    let case = serde_json::json!({
        "inputs": inputs.to_json(),
        "expected": {
            "action_mean": integration::json_rows(&action_mean, NUM_JOINTS),
            "estimate": integration::json_rows(&estimate, common::layout::ESTIMATE_DIM),
            "joint_targets": integration::json_rows(&targets, NUM_JOINTS),
        },
        "tolerance": 1e-5,
    });
    let case_path = dir.join(format!("{name}.json"));
    std::fs::write(&case_path, case.to_string()).expect("write the case");
    let (report, success) = integration::run_python_check(SCRIPT, &[&model, &case_path]);
    assert!(
        success,
        "{name}: onnxruntime and the project differ by more than 1e-5: {report}"
    );
    report
}

#[test]
fn onnx_export_runs_in_onnxruntime_as_in_the_project() {
    if !integration::python_modules_available(
        "onnxruntime, numpy",
        "PPL_REQUIRE_ONNXRUNTIME",
        "pip install onnxruntime numpy",
    ) {
        return;
    }
    let dir = tempfile_dir();
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    for model in ["flat-walker", "crawl-two-core"] {
        let bytes = std::fs::read(root.join("models").join(model).join("policy.safetensors"))
            .expect("shipped policy");
        let policy = PolicyNetworks::from_safetensors(&bytes).expect("policy loads");
        let report = compare(&policy, &dir, model);
        eprintln!("{model}: {report}");
        assert_eq!(report["metadata"]["policy_version"], "7", "{report}");
        assert_eq!(
            report["metadata"][learner::onnx::LAYOUT_VERSION_KEY],
            learner::onnx::LAYOUT_VERSION
        );
        // The same networks with an observation normaliser of non-trivial statistics.
        let mut normalizer = ProprioNormalizer::default();
        let frames: Vec<f32> = (0..PROPRIO_DIM * 50)
            .map(|i| ((i * 37) % 101) as f32 * 0.03 - 1.2)
            .collect();
        normalizer.update(&frames);
        let normalized = policy.with_normalizer(Some(normalizer));
        compare(&normalized, &dir, &format!("{model}-normalized"));
        // Canonicalized (`network.mirror_canonicalization`), normaliser included: the
        // random commands put rows in both halves, so the mirrored branch is compared too.
        let canonical = normalized.with_mirror_canonicalization(true);
        compare(&canonical, &dir, &format!("{model}-canonical"));
    }
    std::fs::remove_dir_all(&dir).ok();
}

fn tempfile_dir() -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("ppl-onnx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    dir
}
