//! Harness for the whole-process tests in `tests/tests/`: locating the built binaries,
//! writing small run configurations, starting and stopping learner, worker and router
//! processes, and reading what the learner wrote.

use std::io::BufRead;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A free TCP port on loopback.
pub fn free_port() -> u16 {
    common::bus::free_loopback_port().expect("a free loopback port")
}

/// A run folder in the system temp dir with a small configuration: 8 envs per worker,
/// batches of two chunks, small networks, a checkpoint every iteration.
pub struct TestRun {
    /// The folder holding `config.toml` and `runs/`.
    pub dir: PathBuf,
    /// The run name.
    pub name: String,
    /// The configuration file.
    pub config: PathBuf,
    /// The learner binary the processes run (`env!("CARGO_BIN_EXE_ppl-learner")` of the test).
    pub learner_binary: PathBuf,
}

impl TestRun {
    /// Creates the folder and writes the configuration, with `extra` TOML appended under the
    /// right sections (`[bus]` keys go in `bus_extra`).
    pub fn new(test_name: &str, bus_extra: &str, learner_binary: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("ppl-it-{test_name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("test run folder");
        let name = test_name.replace('_', "-");
        let config = dir.join("config.toml");
        let text = format!(
            r#"[run]
name = "{name}"
seed = 3
output_dir = "{output}"

[network]
proprio_encoder_hidden = [32]
proprio_decoder_hidden = [16]
ground_encoder_hidden = [16]
space_encoder_hidden = [16]
feature_encoder_hidden = [16]
actor_hidden = [32]
critic_hidden = [32]

[ppo]
batch_env_steps = 384
epochs = 2
minibatches = 2

[bus]
envs_per_worker = 8
checkpoint_every = 1
{bus_extra}
"#,
            output = dir.join("runs").display()
        );
        std::fs::write(&config, text).expect("config file");
        Self {
            dir,
            name,
            config,
            learner_binary: PathBuf::from(learner_binary),
        }
    }

    /// The learner's output folder for this run.
    pub fn run_dir(&self) -> PathBuf {
        self.dir.join("runs").join(&self.name)
    }

    /// Every record of `metrics.jsonl` so far.
    pub fn metrics(&self) -> Vec<serde_json::Value> {
        let Ok(file) = std::fs::File::open(self.run_dir().join("metrics.jsonl")) else {
            return Vec::new();
        };
        std::io::BufReader::new(file)
            .lines()
            .map_while(Result::ok)
            .filter_map(|line| serde_json::from_str(&line).ok())
            .collect()
    }

    /// The last iteration in `metrics.jsonl` (0 when none).
    pub fn last_iteration(&self) -> u64 {
        self.metrics()
            .last()
            .and_then(|m| m["iteration"].as_f64())
            .map_or(0, |i| i as u64)
    }

    /// Starts `learner <args…> --config <config>`, logging to `<name>.log` in the folder.
    pub fn spawn(&self, log_name: &str, args: &[&str]) -> Process {
        let mut with_config: Vec<&str> = args.to_vec();
        let config = self.config.display().to_string();
        with_config.push("--config");
        with_config.push(&config);
        spawn_learner_binary(self, log_name, &with_config)
    }

    /// Starts `learner <args…>` (exactly `args`: add `--config` where the subcommand takes
    /// one) inside the network namespace `namespace`. `ip netns exec` execs the binary, so
    /// the child is the learner process itself and killing it kills the learner.
    pub fn spawn_in_namespace(&self, namespace: &str, log_name: &str, args: &[&str]) -> Process {
        let binary = self.learner_binary.display().to_string();
        let mut command_line = vec!["netns", "exec", namespace, &binary];
        command_line.extend_from_slice(args);
        spawn_program(self, log_name, std::path::Path::new("ip"), &command_line)
    }
}

/// Starts the `learner` binary with exactly `args`, logging to `<log_name>.log` in the run's
/// folder.
pub fn spawn_learner_binary(run: &TestRun, log_name: &str, args: &[&str]) -> Process {
    spawn_program(run, log_name, &run.learner_binary, args)
}

/// Starts `program` with exactly `args`, logging to `<log_name>.log` in the run's folder.
fn spawn_program(
    run: &TestRun,
    log_name: &str,
    program: &std::path::Path,
    args: &[&str],
) -> Process {
    let log_path = run.dir.join(format!("{log_name}.log"));
    let log = std::fs::File::create(&log_path).expect("log file");
    let child = Command::new(program)
        .args(args)
        .stdin(Stdio::null())
        .stdout(log.try_clone().expect("log handle"))
        .stderr(log)
        .spawn()
        .unwrap_or_else(|error| panic!("cannot start {}: {error}", program.display()));
    Process { child, log_path }
}

impl Drop for TestRun {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// A child process that is killed when dropped.
pub struct Process {
    /// The child.
    pub child: Child,
    /// Where its output goes.
    pub log_path: PathBuf,
}

impl Process {
    /// Waits up to `timeout` for the process to exit; returns whether it exited with success.
    pub fn wait_success(&mut self, timeout: Duration) -> bool {
        self.wait_exit(timeout)
            .is_some_and(|status| status.success())
    }

    /// Waits up to `timeout` for the process to exit; its exit status, or `None` while it
    /// still runs.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }

    /// Sends SIGTERM, what SLURM, systemd and Kubernetes send before a kill (panics if
    /// `kill` cannot be run or refuses).
    pub fn terminate(&self) {
        let sent = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .expect("run kill");
        assert!(sent.success(), "kill -TERM {} failed", self.child.id());
    }

    /// Kills the process at once (SIGKILL: no clean-up, like a crash).
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The process's output so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log_path).unwrap_or_default()
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Polls `condition` every 100 ms until it holds or `timeout` passes.
pub fn wait_until(timeout: Duration, mut condition: impl FnMut() -> bool) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if condition() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    condition()
}

/// Whether `python3 -c "import …"` succeeds for `modules` (comma-separated, as in an import
/// statement). When it does not, the calling test should skip, and says why on stderr; unless
/// the environment variable `require_env` is `1` (`.ci/run` sets it where it installs the
/// modules), in which case this panics: CI never skips silently.
pub fn python_modules_available(modules: &str, require_env: &str, install_hint: &str) -> bool {
    let probe = Command::new("python3")
        .args(["-c", &format!("import {modules}")])
        .output();
    let available = probe.is_ok_and(|out| out.status.success());
    if !available {
        assert!(
            std::env::var(require_env).as_deref() != Ok("1"),
            "{require_env}=1 but python3 cannot import {modules}"
        );
        eprintln!("skipped: python3 cannot import {modules} ({install_hint} to run this check)");
    }
    available
}

/// `values` as a JSON array of `width`-wide rows: the input format of the Python checkers in
/// `ops/` (`check_onnx.py`, `check_torch_load.py`).
pub fn json_rows(values: &[f32], width: usize) -> serde_json::Value {
    values
        .chunks(width)
        .map(|row| row.to_vec())
        .collect::<Vec<_>>()
        .into()
}

/// Runs `python3 script args…` and returns the JSON object it printed on stdout and whether
/// it exited 0.
///
/// # Panics
/// When python3 cannot start or prints no JSON (its stderr is in the message).
pub fn run_python_check(script: &str, args: &[&std::path::Path]) -> (serde_json::Value, bool) {
    let output = Command::new("python3")
        .arg(script)
        .args(args)
        .output()
        .expect("python3 runs");
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap_or_else(|_| {
        panic!(
            "{script} printed no report:\n{}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    (report, output.status.success())
}

/// One batch of inputs of the acting policy: o_H uniform in ±1.5 (o_p its newest frame) and
/// commands uniform in ±1, seeded; what the Python checkers run both implementations on.
pub struct PolicyInputs {
    /// Rows.
    pub batch: usize,
    /// o_H `[batch, 210]`.
    pub history: Vec<f32>,
    /// o_p `[batch, 42]`.
    pub proprio: Vec<f32>,
    /// Command `[batch, 3]`.
    pub command: Vec<f32>,
}

impl PolicyInputs {
    /// `batch` random rows from `seed`.
    pub fn random(batch: usize, seed: u64) -> Self {
        use common::layout::{COMMAND_DIM, HISTORY_DIM, PROPRIO_DIM};
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut uniform = |len: usize, scale: f32| -> Vec<f32> {
            (0..len).map(|_| rng.random_range(-scale..scale)).collect()
        };
        let history = uniform(batch * HISTORY_DIM, 1.5);
        let proprio = history
            .chunks(HISTORY_DIM)
            .flat_map(|h| h[HISTORY_DIM - PROPRIO_DIM..].to_vec())
            .collect();
        let command = uniform(batch * COMMAND_DIM, 1.0);
        Self {
            batch,
            history,
            proprio,
            command,
        }
    }

    /// The `inputs` object of a checker's case file.
    pub fn to_json(&self) -> serde_json::Value {
        use common::layout::{COMMAND_DIM, HISTORY_DIM, PROPRIO_DIM};
        serde_json::json!({
            "history": json_rows(&self.history, HISTORY_DIM),
            "proprio": json_rows(&self.proprio, PROPRIO_DIM),
            "command": json_rows(&self.command, COMMAND_DIM),
        })
    }
}
