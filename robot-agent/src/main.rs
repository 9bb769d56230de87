//! The `robot-agent` binary. Its subcommands arrive with their issues; until then it says so.

fn main() -> anyhow::Result<()> {
    anyhow::bail!(
        "robot-agent: nothing to run yet; the command line arrives with the end-to-end issue"
    )
}
