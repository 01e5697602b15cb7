//! Temporary driver of the learner benchmark until `learner bench --json` exists:
//! `cargo run --release -p learner --example bench`.

fn main() -> anyhow::Result<()> {
    let report = learner::bench::run_bench()?;
    println!("{report}");
    Ok(())
}
