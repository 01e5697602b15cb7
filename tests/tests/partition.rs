//! A network partition between hosts (issue 19): the router and the learner in one network
//! namespace, two workers in two others, joined by veth links that the test makes. One
//! worker's link is cut for longer than Zenoh's lease and then healed: training must go on
//! through the cut, the worker must rejoin, and nothing may be counted twice.
//!
//! Making namespaces needs root (`CAP_SYS_ADMIN`, `CAP_NET_ADMIN`) and iproute2's `ip`.
//! Where they are missing the test says so on stderr and skips, unless
//! `PPL_REQUIRE_NETNS=1`, which makes a missing capability a failure.

use integration::{wait_until, Process, TestRun};
use std::process::Command;
use std::time::{Duration, Instant};

const LEARNER: &str = env!("CARGO_BIN_EXE_ppl-learner");

/// Zenoh's default lease (`transport.link.tx.lease`): a peer silent this long is gone.
const ZENOH_LEASE: Duration = Duration::from_secs(10);

/// How long the worker's link stays cut: well past the lease, so that both sides close it.
const CUT: Duration = Duration::from_secs(18);

const LONG: Duration = Duration::from_secs(240);

/// The test config's batch: `ppo.batch_env_steps` of [`TestRun`].
const BATCH_ENV_STEPS: f64 = 384.0;

/// Runs `ip <args…>`; whether it succeeded, with its stderr.
fn ip(args: &[&str]) -> Result<(), String> {
    let output = Command::new("ip")
        .args(args)
        .output()
        .map_err(|error| format!("cannot run ip: {error}"))?;
    if output.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&output.stderr).trim()
        ))
    }
}

/// A hub namespace and one namespace per worker, each worker joined to the hub by a veth
/// pair on its own /24 (hub `10.231.<k>.1`, worker `10.231.<k>.2`). Deleted on drop.
struct Namespaces {
    hub: String,
    workers: Vec<String>,
    /// The hub-side interface of each worker's link.
    hub_links: Vec<String>,
}

impl Namespaces {
    /// Makes the namespaces and links, or says why it cannot.
    fn make(workers: usize) -> Result<Self, String> {
        let tag = std::process::id();
        let namespaces = Self {
            hub: format!("ppl{tag}hub"),
            workers: (1..=workers).map(|k| format!("ppl{tag}w{k}")).collect(),
            hub_links: (1..=workers).map(|k| format!("p{tag}h{k}")).collect(),
        };
        namespaces.delete();
        ip(&["netns", "add", &namespaces.hub])?;
        ip(&["-n", &namespaces.hub, "link", "set", "lo", "up"])?;
        for (k, (worker, hub_link)) in namespaces
            .workers
            .iter()
            .zip(&namespaces.hub_links)
            .enumerate()
        {
            let worker_link = format!("p{tag}w{}", k + 1);
            ip(&["netns", "add", worker])?;
            ip(&["-n", worker, "link", "set", "lo", "up"])?;
            ip(&[
                "link",
                "add",
                hub_link,
                "type",
                "veth",
                "peer",
                "name",
                &worker_link,
            ])?;
            ip(&["link", "set", hub_link, "netns", &namespaces.hub])?;
            ip(&["link", "set", &worker_link, "netns", worker])?;
            let subnet = k + 1;
            ip(&[
                "-n",
                &namespaces.hub,
                "addr",
                "add",
                &format!("10.231.{subnet}.1/24"),
                "dev",
                hub_link,
            ])?;
            ip(&[
                "-n",
                worker,
                "addr",
                "add",
                &format!("10.231.{subnet}.2/24"),
                "dev",
                &worker_link,
            ])?;
            ip(&["-n", &namespaces.hub, "link", "set", hub_link, "up"])?;
            ip(&["-n", worker, "link", "set", &worker_link, "up"])?;
        }
        Ok(namespaces)
    }

    /// The router's address as worker `k` (from 1) sees it.
    fn router_endpoint_for_worker(k: usize) -> String {
        format!("tcp/10.231.{k}.1:7447")
    }

    /// Cuts (`up = false`) or heals worker `k`'s link at the hub.
    fn set_worker_link(&self, k: usize, up: bool) {
        let state = if up { "up" } else { "down" };
        ip(&[
            "-n",
            &self.hub,
            "link",
            "set",
            &self.hub_links[k - 1],
            state,
        ])
        .expect("set the worker's link");
    }

    fn delete(&self) {
        for namespace in self.workers.iter().chain([&self.hub]) {
            let _ = ip(&["netns", "del", namespace]);
        }
    }
}

impl Drop for Namespaces {
    fn drop(&mut self) {
        self.delete();
    }
}

/// The newest value of metric `key` (`None` before the first iteration or where absent).
fn newest(run: &TestRun, key: &str) -> Option<f64> {
    run.metrics().last().and_then(|m| m[key].as_f64())
}

fn accepted_from(run: &TestRun, worker: u32) -> f64 {
    newest(run, &format!("bus/accepted_chunks_worker_{worker}")).unwrap_or(0.0)
}

#[test]
fn a_worker_cut_off_past_the_lease_rejoins_and_nothing_is_counted_twice() {
    let namespaces = match Namespaces::make(2) {
        Ok(namespaces) => namespaces,
        Err(why) => {
            assert!(
                std::env::var("PPL_REQUIRE_NETNS").as_deref() != Ok("1"),
                "PPL_REQUIRE_NETNS=1 but network namespaces cannot be made: {why}"
            );
            eprintln!("skipped: network namespaces cannot be made here ({why}); run as root");
            return;
        }
    };
    let run = TestRun::new("partition", "mode = \"client\"\nlisten = []", LEARNER);
    let config = run.config.display().to_string();
    // Processes are declared after the namespaces, so they are killed before the namespaces
    // go.
    let mut router = run.spawn_in_namespace(
        &namespaces.hub,
        "router",
        &["router", "--listen", "tcp/0.0.0.0:7447"],
    );
    std::thread::sleep(Duration::from_millis(500));
    let mut learner = run.spawn_in_namespace(
        &namespaces.hub,
        "learner",
        &[
            "train",
            "--max-iterations",
            "100000",
            "--set",
            "bus.connect=[\"tcp/127.0.0.1:7447\"]",
            "--config",
            &config,
        ],
    );
    let mut workers: Vec<Process> = (1..=2)
        .map(|k| {
            let endpoint = Namespaces::router_endpoint_for_worker(k);
            let id = k.to_string();
            run.spawn_in_namespace(
                &namespaces.workers[k - 1],
                &format!("worker-{k}"),
                &[
                    "worker",
                    "--connect",
                    &endpoint,
                    "--worker-id",
                    &id,
                    "--config",
                    &config,
                ],
            )
        })
        .collect();
    let logs = |learner: &Process, workers: &[Process], router: &Process| {
        format!(
            "learner:\n{}\nworker 1:\n{}\nworker 2:\n{}\nrouter:\n{}",
            learner.log(),
            workers[0].log(),
            workers[1].log(),
            router.log()
        )
    };

    // Both workers feed the run.
    assert!(
        wait_until(LONG, || accepted_from(&run, 1) > 0.0
            && accepted_from(&run, 2) > 0.0
            && run.last_iteration() >= 3),
        "the run did not start with both workers:\n{}",
        logs(&learner, &workers, &router)
    );

    // Cut worker 1 off for longer than the lease.
    namespaces.set_worker_link(1, false);
    let cut_at = Instant::now();
    let iteration_at_cut = run.last_iteration();
    let worker_1_before = accepted_from(&run, 1);
    let noticed = wait_until(ZENOH_LEASE + Duration::from_secs(10), || {
        newest(&run, "charts/live_workers") == Some(1.0)
    });
    let noticed_after = cut_at.elapsed();
    assert!(
        noticed,
        "the learner never saw worker 1 go:\n{}",
        logs(&learner, &workers, &router)
    );
    std::thread::sleep(CUT.saturating_sub(cut_at.elapsed()));
    let iteration_at_heal = run.last_iteration();
    let worker_1_during_cut = accepted_from(&run, 1);
    assert!(
        iteration_at_heal >= iteration_at_cut + 3,
        "training stalled while worker 1 was cut off ({iteration_at_cut} → {iteration_at_heal}):\n{}",
        logs(&learner, &workers, &router)
    );

    // Heal: worker 1 reconnects by itself and its chunks count again.
    namespaces.set_worker_link(1, true);
    let healed_at = Instant::now();
    let rejoined = wait_until(LONG, || {
        accepted_from(&run, 1) > worker_1_during_cut
            && newest(&run, "charts/live_workers") == Some(2.0)
    });
    let rejoined_after = healed_at.elapsed();
    assert!(
        rejoined,
        "worker 1 did not rejoin after the link healed:\n{}",
        logs(&learner, &workers, &router)
    );
    let iteration_at_rejoin = run.last_iteration();
    println!(
        "partition figures: lease {:.0} s, cut {:.0} s; the learner saw worker 1 go after {:.1} s; \
         iterations {iteration_at_cut} → {iteration_at_heal} during the cut; worker 1's chunks \
         counted again {:.1} s after the heal (iteration {iteration_at_rejoin}); worker 1 \
         chunks accepted {worker_1_before} before, {worker_1_during_cut} at the heal",
        ZENOH_LEASE.as_secs_f64(),
        CUT.as_secs_f64(),
        noticed_after.as_secs_f64(),
        rejoined_after.as_secs_f64(),
    );

    // Stop the run as a scheduler would; every process ends cleanly, worker 1 included.
    learner.terminate();
    assert!(
        learner.wait_success(LONG),
        "the learner did not stop cleanly:\n{}",
        logs(&learner, &workers, &router)
    );
    for (k, worker) in workers.iter_mut().enumerate() {
        assert!(
            worker.wait_success(Duration::from_secs(60)),
            "worker {} did not stop on the learner's stop:\n{}",
            k + 1,
            worker.log()
        );
    }

    // No iteration lost and nothing counted twice: one record per iteration, 1, 2, 3 … with
    // no gap or repeat, every iteration exactly one batch of env steps, no duplicate chunk,
    // every accepted chunk counted once under its worker. (Chunks in flight when the link
    // went down are lost; `bus/lost` counts them.)
    let metrics = run.metrics();
    for (index, record) in metrics.iter().enumerate() {
        let iteration = record["iteration"].as_f64().expect("iteration");
        assert_eq!(iteration, (index + 1) as f64, "iterations: {metrics:?}");
        assert_eq!(
            record["env_steps"].as_f64(),
            Some(iteration * BATCH_ENV_STEPS),
            "{record}"
        );
    }
    let last = metrics.last().expect("metrics");
    assert_eq!(last["bus/duplicate"].as_f64(), Some(0.0), "{last}");
    let by_worker = accepted_from(&run, 1) + accepted_from(&run, 2);
    assert_eq!(
        last["bus/accepted_chunks"].as_f64(),
        Some(by_worker),
        "{last}"
    );
    router.kill();
}
