//! `learner`: trains PPL policies (`train`, `train --local`), benchmarks the network math
//! (`bench`), and in local mode re-runs itself as a rollout worker (`worker`).

fn main() -> std::process::ExitCode {
    learner::cli::main()
}
