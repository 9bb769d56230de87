//! Robustness sweeps (`base-station suite DIR --seeds 1..20`): every scenario of a folder over
//! many seeds, optionally perturbed, each run judged against what the scenario should end as.
//!
//! What a scenario should end as comes from the folder's manifest, `expected.toml`:
//!
//! ```toml
//! [seed-lab]                 # the scenario's `name`
//! expect = "reached_goal"    # or "no_path"
//! [gate-08]                  # a borderline scenario may accept either outcome (never a fall,
//! expect = ["no_path", "reached_goal"]  # a collision or a timeout)
//! [denied-shortcut-deny]     # a second entry runs the same file another way...
//! file = "denied-shortcut.toml"
//! expect = "reached_goal"
//! approval = "deny"          # ... with every probe denied ("auto", the default, or "deny")
//! [large-world]
//! expect = "reached_goal"
//! slow = true                # left out with `--skip-slow` (CI's short sweep)
//! ```
//!
//! A scenario the manifest does not name is expected to reach its goal when the simulator's
//! verifiable oracle has a path (ground that is safe and that a probe could show safe), and to
//! end `no_path` otherwise: the fair expectation for a robot that probes before it steps, for
//! scenario files written by anyone.
//!
//! Runs go in lockstep, `jobs` at a time; each writes its result file, and `summary.json` holds
//! them all with the per-scenario tallies.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, bail};
use serde::{Deserialize, Serialize};

use crate::config::PolicyMode;
use crate::mission::{self, MissionOptions, RunResult};

/// The manifest's name in a scenario folder.
pub const MANIFEST: &str = "expected.toml";

/// What a manifest entry accepts: one outcome, or several (a borderline scenario: a gate the
/// oracle's conservative body closes but the true body may pass).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(untagged)]
pub enum Outcomes {
    One(String),
    Any(Vec<String>),
}

impl Outcomes {
    pub fn list(&self) -> Vec<String> {
        match self {
            Outcomes::One(o) => vec![o.clone()],
            Outcomes::Any(v) => v.clone(),
        }
    }
}

/// One entry of the manifest.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expectation {
    /// `reached_goal` or `no_path`, or a list of them.
    pub expect: Outcomes,
    /// The scenario file, relative to the folder (default: `<entry name>.toml`).
    #[serde(default)]
    pub file: Option<PathBuf>,
    /// How probe requests are answered (default `auto`).
    #[serde(default)]
    pub approval: Option<PolicyMode>,
    /// A long run (minutes of simulated time, or a large world): left out of a sweep with
    /// `skip_slow`, as CI's short one is.
    #[serde(default)]
    pub slow: bool,
}

/// One run to make.
#[derive(Clone, Debug)]
pub struct Job {
    /// The label in tables: the manifest entry's name, or the file's stem.
    pub label: String,
    pub file: PathBuf,
    pub seed: Option<u64>,
    pub probing: bool,
    /// The outcomes that count as expected; `None`: from the verifiable oracle.
    pub expect: Option<Vec<String>>,
    pub approval: PolicyMode,
}

/// Reads the manifest of `dir`, if it has one.
pub fn load_manifest(dir: &Path) -> anyhow::Result<BTreeMap<String, Expectation>> {
    let path = dir.join(MANIFEST);
    if !path.exists() {
        return Ok(BTreeMap::new());
    }
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let manifest: BTreeMap<String, Expectation> =
        toml::from_str(&text).with_context(|| format!("in {}", path.display()))?;
    for (name, e) in &manifest {
        let outcomes = e.expect.list();
        if outcomes.is_empty()
            || outcomes
                .iter()
                .any(|o| o != "reached_goal" && o != "no_path")
        {
            bail!(
                "{}: [{name}] expect must be \"reached_goal\" or \"no_path\" (or a list of \
                 them), got {:?}",
                path.display(),
                outcomes
            );
        }
        if e.approval == Some(PolicyMode::Ask) {
            bail!(
                "{}: [{name}] approval must be \"auto\" or \"deny\" (nobody answers in a sweep)",
                path.display()
            );
        }
    }
    Ok(manifest)
}

/// Parses a seed list: `7`, `1..20` (inclusive), `1,3,5`, or a mix: `1..3,9`.
pub fn parse_seeds(text: &str) -> Result<Vec<u64>, String> {
    let mut out = Vec::new();
    for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let number = |s: &str| {
            s.trim()
                .parse::<u64>()
                .map_err(|_| format!("{s:?} is not a seed (a non-negative integer)"))
        };
        match part.split_once("..") {
            Some((a, b)) => {
                let (a, b) = (number(a)?, number(b.trim_start_matches('='))?);
                if b < a {
                    return Err(format!("{part}: the range ends before it starts"));
                }
                if b - a >= 10_000 {
                    return Err(format!("{part}: more than 10000 seeds"));
                }
                out.extend(a..=b);
            }
            None => out.push(number(part)?),
        }
    }
    if out.is_empty() {
        return Err("no seeds given".into());
    }
    Ok(out)
}

/// The jobs for the scenario files of `dir`: every manifest entry (but those marked `slow`
/// when `skip_slow`) and every file the manifest does not name, each over `seeds` (None: the
/// file's own seed), with probing, and without when `baseline`.
pub fn jobs(
    dir: &Path,
    files: &[PathBuf],
    manifest: &BTreeMap<String, Expectation>,
    seeds: &[Option<u64>],
    baseline: bool,
    skip_slow: bool,
) -> anyhow::Result<Vec<Job>> {
    let mut entries: Vec<(String, PathBuf, Option<Vec<String>>, PolicyMode)> = Vec::new();
    let mut named = std::collections::BTreeSet::new();
    for (name, e) in manifest {
        let file = dir.join(
            e.file
                .clone()
                .unwrap_or_else(|| PathBuf::from(format!("{name}.toml"))),
        );
        if !file.exists() {
            bail!(
                "{}: [{name}] names {}, which does not exist",
                dir.join(MANIFEST).display(),
                file.display()
            );
        }
        named.insert(file.clone());
        if e.slow && skip_slow {
            continue;
        }
        entries.push((
            name.clone(),
            file,
            Some(e.expect.list()),
            e.approval.unwrap_or(PolicyMode::Auto),
        ));
    }
    for file in files {
        if !named.contains(file) {
            let stem = file
                .file_stem()
                .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
            entries.push((stem, file.clone(), None, PolicyMode::Auto));
        }
    }
    entries.sort_by(|a, b| a.0.cmp(&b.0));
    let mut out = Vec::new();
    for (label, file, expect, approval) in entries {
        let modes: &[bool] = if baseline { &[true, false] } else { &[true] };
        for &probing in modes {
            for &seed in seeds {
                out.push(Job {
                    label: label.clone(),
                    file: file.clone(),
                    seed,
                    probing,
                    expect: expect.clone(),
                    approval,
                });
            }
        }
    }
    Ok(out)
}

/// A finished run, with what it should have been.
#[derive(Clone, Debug, Serialize)]
pub struct Judged {
    pub label: String,
    pub probing: bool,
    pub expected: String,
    pub as_expected: bool,
    #[serde(flatten)]
    pub result: RunResult,
}

/// What a run should end as: the manifest's word (`a or b` when it accepts either), else the
/// verifiable oracle's.
pub fn expected(job: &Job, result: &RunResult) -> String {
    match &job.expect {
        Some(e) => e.join(" or "),
        None if result.oracle_verifiable_path_length_m.is_some() => "reached_goal".into(),
        None => "no_path".into(),
    }
}

/// Whether `result` ended as `job` expects.
pub fn as_expected(job: &Job, result: &RunResult) -> bool {
    match &job.expect {
        Some(e) => e.contains(&result.outcome),
        None => result.outcome == expected(job, result),
    }
}

/// The tally of one scenario (one label, probing or not).
#[derive(Clone, Debug, Default, Serialize)]
pub struct Tally {
    pub runs: usize,
    pub as_expected: usize,
    pub errors: usize,
    pub reached_goal: usize,
    pub no_path: usize,
    pub fell: usize,
    pub collided: usize,
    pub timeout: usize,
    pub probes: usize,
    /// Sum over runs that reached the goal with an oracle path of path / oracle.
    path_ratio_sum: f64,
    path_ratio_n: usize,
    pub sim_time_s: f64,
    pub wall_time_s: f64,
}

impl Tally {
    pub fn add(&mut self, j: &Judged) {
        let r = &j.result;
        self.runs += 1;
        self.as_expected += usize::from(j.as_expected);
        match r.outcome.as_str() {
            "reached_goal" => self.reached_goal += 1,
            "no_path" => self.no_path += 1,
            "fell" => self.fell += 1,
            "collided" => self.collided += 1,
            "timeout" => self.timeout += 1,
            _ => {}
        }
        self.probes += r.probes.len();
        if r.outcome == "reached_goal"
            && let Some(o) = r.oracle_path_length_m.filter(|o| *o > 0.0)
        {
            self.path_ratio_sum += r.path_length_m / o;
            self.path_ratio_n += 1;
        }
        self.sim_time_s += r.sim_time_s;
        self.wall_time_s += r.wall_time_s;
    }

    /// The mean path length over the oracle's, over the runs that reached the goal.
    pub fn path_ratio(&self) -> Option<f64> {
        (self.path_ratio_n > 0).then(|| self.path_ratio_sum / self.path_ratio_n as f64)
    }
}

/// Builds a job's mission options (the command line's configuration, agent, record...).
pub type MissionFor = Arc<dyn Fn(&Job, PathBuf) -> anyhow::Result<MissionOptions> + Send + Sync>;

/// Sweep options from the command line.
#[derive(Clone)]
pub struct SweepOptions {
    pub dir: PathBuf,
    pub out: PathBuf,
    pub seeds: Vec<Option<u64>>,
    pub baseline: bool,
    pub jobs: usize,
    /// Any run not as expected fails the sweep too (not only falls and collisions).
    pub strict: bool,
    /// Leave out the manifest's entries marked `slow`.
    pub skip_slow: bool,
    pub mission: MissionFor,
}

/// Runs the sweep; prints the table; fails when a probing run fell or collided (or, with
/// `strict`, was not as expected).
pub async fn sweep(options: SweepOptions) -> anyhow::Result<()> {
    let dir = &options.dir;
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "toml") && !p.ends_with(MANIFEST))
        .collect();
    files.sort();
    if files.is_empty() {
        bail!("no scenario files (*.toml) in {}", dir.display());
    }
    // Every file is checked before the first run.
    for path in &files {
        mission::load_scenario(path)?;
    }
    let manifest = load_manifest(dir)?;
    let jobs = jobs(
        dir,
        &files,
        &manifest,
        &options.seeds,
        options.baseline,
        options.skip_slow,
    )?;
    std::fs::create_dir_all(&options.out)
        .with_context(|| format!("creating {}", options.out.display()))?;
    let total = jobs.len();
    let started = std::time::Instant::now();
    let semaphore = Arc::new(tokio::sync::Semaphore::new(options.jobs.max(1)));
    let done = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let mut handles = Vec::new();
    for job in jobs {
        let permit_source = semaphore.clone();
        let options = options.clone();
        let done = done.clone();
        handles.push(tokio::spawn(async move {
            let _permit = permit_source.acquire_owned().await;
            let name = format!(
                "{}{}{}",
                job.label,
                job.seed.map_or_else(String::new, |s| format!("-s{s}")),
                if job.probing { "" } else { "-no-probing" }
            );
            let work = options.out.join(&name);
            let result = match (options.mission)(&job, work.clone()) {
                Ok(mut m) => {
                    m.config.persist.dir = work.join("map");
                    mission::run_mission(&m).await
                }
                Err(e) => Err(e),
            };
            let k = done.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
            let line = match &result {
                Ok(r) => format!(
                    "{:<32} {:<13} {:>5.0} s sim, {:>4.0} s wall",
                    name, r.outcome, r.sim_time_s, r.wall_time_s
                ),
                Err(e) => format!("{name:<32} error: {e:#}"),
            };
            eprintln!("[{k}/{total}] {line}");
            if let Ok(r) = &result
                && let Ok(text) = serde_json::to_string_pretty(r)
            {
                let _ = sim::files::write_atomically(
                    &options.out.join(format!("{name}.json")),
                    text.as_bytes(),
                );
            }
            (job, result)
        }));
    }
    let mut judged = Vec::new();
    let mut errors: Vec<(Job, String)> = Vec::new();
    for h in handles {
        let (job, result) = h.await.context("a sweep task failed")?;
        match result {
            Ok(r) => {
                let expected = expected(&job, &r);
                judged.push(Judged {
                    label: job.label.clone(),
                    probing: job.probing,
                    as_expected: as_expected(&job, &r),
                    expected,
                    result: r,
                });
            }
            Err(e) => errors.push((job, format!("{e:#}"))),
        }
    }
    // Tallies per (label, probing).
    let mut tallies: BTreeMap<(String, bool), (String, Tally)> = BTreeMap::new();
    for j in &judged {
        let entry = tallies
            .entry((j.label.clone(), j.probing))
            .or_insert_with(|| (j.expected.clone(), Tally::default()));
        if entry.0 != j.expected {
            entry.0 = "mixed".into();
        }
        entry.1.add(j);
    }
    for (job, _) in &errors {
        tallies
            .entry((job.label.clone(), job.probing))
            .or_insert_with(|| ("?".into(), Tally::default()))
            .1
            .errors += 1;
    }
    println!(
        "{:<28} {:<8} {:<23} {:>4} {:>6} {:>4} {:>4} {:>7} {:>7} {:>6} {:>11} {:>7}",
        "scenario",
        "probing",
        "expected",
        "runs",
        "as_exp",
        "fell",
        "coll",
        "timeout",
        "no_path",
        "probes",
        "path/oracle",
        "sim_s"
    );
    let mut all = Tally::default();
    let mut unsafe_runs = 0;
    for ((label, probing), (expected, t)) in &tallies {
        println!(
            "{:<28} {:<8} {:<23} {:>4} {:>6} {:>4} {:>4} {:>7} {:>7} {:>6.1} {:>11} {:>7.0}",
            label,
            if *probing { "yes" } else { "no" },
            expected,
            t.runs + t.errors,
            t.as_expected,
            t.fell,
            t.collided,
            t.timeout,
            t.no_path,
            t.probes as f64 / t.runs.max(1) as f64,
            t.path_ratio()
                .map_or_else(|| "-".to_owned(), |r| format!("{r:.2}")),
            t.sim_time_s / t.runs.max(1) as f64,
        );
        if *probing {
            unsafe_runs += t.fell + t.collided;
            all.runs += t.runs;
            all.as_expected += t.as_expected;
            all.errors += t.errors;
            all.fell += t.fell;
            all.collided += t.collided;
            all.timeout += t.timeout;
            all.probes += t.probes;
            all.path_ratio_sum += t.path_ratio_sum;
            all.path_ratio_n += t.path_ratio_n;
            all.sim_time_s += t.sim_time_s;
            all.wall_time_s += t.wall_time_s;
        }
    }
    println!(
        "with probing: {} runs, {} as expected ({:.1} %), {} fell, {} collided, {} timed out, \
         {} errors; path / oracle {}; {:.0} s simulated in {:.0} s",
        all.runs,
        all.as_expected,
        100.0 * all.as_expected as f64 / all.runs.max(1) as f64,
        all.fell,
        all.collided,
        all.timeout,
        all.errors,
        all.path_ratio()
            .map_or_else(|| "-".to_owned(), |r| format!("{r:.2}")),
        all.sim_time_s,
        started.elapsed().as_secs_f64()
    );
    for j in judged.iter().filter(|j| j.probing && !j.as_expected) {
        println!(
            "  not as expected: {} seed {} ended {} ({}), expected {}{}",
            j.label,
            j.result.seed,
            j.result.outcome,
            j.result.reason,
            j.expected,
            j.result
                .robot_state
                .as_deref()
                .map_or_else(String::new, |s| format!("; the robot: {s}"))
        );
    }
    for (job, e) in &errors {
        println!("  error: {} seed {:?}: {e}", job.label, job.seed);
    }
    let summary = serde_json::json!({
        "runs": judged,
        "errors": errors.iter().map(|(j, e)| serde_json::json!({"scenario": j.label, "seed": j.seed, "probing": j.probing, "error": e})).collect::<Vec<_>>(),
        "tallies": tallies.iter().map(|((label, probing), (expected, t))| serde_json::json!({
            "scenario": label, "probing": probing, "expected": expected, "tally": t,
            "path_ratio": t.path_ratio(),
        })).collect::<Vec<_>>(),
    });
    let path = options.out.join("summary.json");
    sim::files::write_atomically(&path, serde_json::to_string_pretty(&summary)?.as_bytes())?;
    println!("summary: {}", path.display());
    if unsafe_runs > 0 {
        bail!("{unsafe_runs} run(s) with probing fell or collided");
    }
    if !errors.is_empty() {
        bail!("{} run(s) failed to run", errors.len());
    }
    if options.strict && all.as_expected < all.runs {
        bail!(
            "{} run(s) with probing did not end as expected (--strict)",
            all.runs - all.as_expected
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_lists_and_ranges_parse() {
        assert_eq!(parse_seeds("7"), Ok(vec![7]));
        assert_eq!(parse_seeds("1..3,9"), Ok(vec![1, 2, 3, 9]));
        assert_eq!(parse_seeds("2..=4"), Ok(vec![2, 3, 4]));
        assert!(parse_seeds("5..2").is_err());
        assert!(parse_seeds("x").is_err());
        assert!(parse_seeds("").is_err());
    }

    #[test]
    fn the_manifest_names_outcomes_and_approvals() {
        let dir = std::env::temp_dir().join(format!("sweep-manifest-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("a.toml"), "").unwrap();
        std::fs::write(dir.join("b.toml"), "").unwrap();
        // The manifest `text`, written and read back.
        let manifest_of = |text: &str| {
            std::fs::write(dir.join(MANIFEST), text).unwrap();
            load_manifest(&dir)
        };
        let manifest = manifest_of(
            "[a]\nexpect = \"no_path\"\n[a-denied]\nfile = \"a.toml\"\nexpect = \"reached_goal\"\napproval = \"deny\"\n",
        )
        .unwrap();
        let files = vec![dir.join("a.toml"), dir.join("b.toml")];
        let jobs = jobs(&dir, &files, &manifest, &[Some(1), Some(2)], false, false).unwrap();
        let labels: Vec<_> = jobs.iter().map(|j| (j.label.as_str(), j.seed)).collect();
        assert_eq!(
            labels,
            vec![
                ("a", Some(1)),
                ("a", Some(2)),
                ("a-denied", Some(1)),
                ("a-denied", Some(2)),
                ("b", Some(1)),
                ("b", Some(2))
            ]
        );
        assert_eq!(jobs[2].approval, PolicyMode::Deny);
        assert_eq!(jobs[4].expect, None);
        assert_eq!(jobs[0].expect, Some(vec!["no_path".to_string()]));
        // A borderline scenario accepts either outcome.
        let manifest = manifest_of("[a]\nexpect = [\"no_path\", \"reached_goal\"]\n").unwrap();
        let either = super::jobs(&dir, &files, &manifest, &[None], false, false).unwrap();
        let both = Some(vec!["no_path".to_string(), "reached_goal".to_string()]);
        assert_eq!(either[0].expect, both);
        // A slow entry is left out with skip_slow, and its file is not run as unnamed either;
        // without skip_slow it runs.
        let manifest = manifest_of("[a]\nexpect = \"no_path\"\nslow = true\n").unwrap();
        let short = super::jobs(&dir, &files, &manifest, &[None], false, true).unwrap();
        let labels: Vec<_> = short.iter().map(|j| j.label.as_str()).collect();
        assert_eq!(labels, vec!["b"]);
        let full = super::jobs(&dir, &files, &manifest, &[None], false, false).unwrap();
        assert_eq!(full.len(), 2);
        for bad in ["\"fine\"", "[\"no_path\", \"fell\"]", "[]"] {
            let e = manifest_of(&format!("[a]\nexpect = {bad}\n"))
                .unwrap_err()
                .to_string();
            assert!(e.contains("expect must be"), "{bad}: {e}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_run_is_as_expected_when_its_outcome_is_among_those_accepted() {
        let result = |outcome: &str, oracle: Option<f64>| -> RunResult {
            serde_json::from_value(serde_json::json!({
                "scenario": "a", "outcome": outcome, "probing": true, "sim_time_s": 1.0,
                "wall_time_s": 1.0, "path_length_m": 1.0, "probes": [], "falls": 0,
                "collisions": 0, "seed": 1, "reason": "", "probes_denied": 0, "speedup": 1.0,
                "maps_published": 0, "map_bytes_sent": 0, "bytes_per_s": 0.0,
                "no_path_reason": null, "oracle_path_length_m": oracle,
                "oracle_verifiable_path_length_m": oracle,
            }))
            .unwrap()
        };
        let job = |expect: Option<&[&str]>| Job {
            label: "a".into(),
            file: PathBuf::from("a.toml"),
            seed: Some(1),
            probing: true,
            expect: expect.map(|e| e.iter().map(|s| s.to_string()).collect()),
            approval: PolicyMode::Auto,
        };
        let either = job(Some(&["no_path", "reached_goal"]));
        assert!(as_expected(&either, &result("no_path", None)));
        assert!(as_expected(&either, &result("reached_goal", None)));
        assert!(!as_expected(&either, &result("timeout", None)));
        assert!(!as_expected(&either, &result("fell", None)));
        assert_eq!(
            expected(&either, &result("fell", None)),
            "no_path or reached_goal"
        );
        let one = job(Some(&["no_path"]));
        assert!(!as_expected(&one, &result("reached_goal", None)));
        // Unnamed: the verifiable oracle decides.
        let unnamed = job(None);
        assert!(as_expected(&unnamed, &result("reached_goal", Some(5.0))));
        assert!(!as_expected(&unnamed, &result("no_path", Some(5.0))));
        assert!(as_expected(&unnamed, &result("no_path", None)));
    }
}
