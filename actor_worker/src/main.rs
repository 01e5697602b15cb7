//! `actor_worker`: runs rollout workers against a learner (`work`) and benchmarks the
//! simulator (`bench`).

fn main() -> std::process::ExitCode {
    actor_worker::cli::main()
}
