//! The `learner` command line, built inside this crate so that `cargo test` always runs the
//! whole-process tests against a binary of the current source (Cargo builds a package's own
//! binaries for its integration tests, not other packages').

fn main() -> std::process::ExitCode {
    learner::cli::main()
}
