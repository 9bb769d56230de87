//! The `base-station` binary. Its subcommands arrive with their issues; until then it says so.

fn main() -> anyhow::Result<()> {
    anyhow::bail!("base-station: nothing to run yet; the command line arrives with the end-to-end issue")
}
