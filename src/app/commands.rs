//! The long commands: `run`, `bench`, `replay`, `export`, `study` and `tune`, each with its
//! arguments.

use anyhow::{bail, Context, Result};
use clap::Args;
use std::path::PathBuf;

use super::signals::{interrupt_flag, Interrupted};
use crate::config::Config;
use crate::runner::run::{self, RunOptions};

/// The arguments of `granflow run`.
#[derive(Args)]
pub struct RunArgs {
    /// The run's TOML configuration (see README for every field).
    #[arg(long, conflicts_with = "preset")]
    pub config: Option<PathBuf>,
    /// One of the paper's cases (see `granflow presets`), e.g. EV2.
    #[arg(long)]
    pub preset: Option<String>,
    /// Worker threads (default: all cores; a step runs its contact pass on one of them where
    /// that was measured faster: small systems, or other jobs holding cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output directory (default: the next free runs/run-NNNN).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write the recording here instead of DIR/trajectory.mcap (must not exist).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Continue the run in this directory from its checkpoint.
    #[arg(long, conflicts_with_all = ["config", "out"])]
    pub resume: Option<PathBuf>,
    /// Verlet skin [d] in place of `neighbor.skin`; with --resume, the list takes it from the
    /// checkpoint's step on (the same physics, other bits; noted in DIR/neighbor_changes.csv).
    #[arg(long)]
    pub skin: Option<f64>,
    /// When the Verlet list is rebuilt, in place of `neighbor.rebuild`: "flow" or
    /// "displacement" (LAMMPS's test); with --resume, as --skin.
    #[arg(long, value_parser = crate::config::RebuildRule::NAMES.map(|(n, _)| n))]
    pub rebuild: Option<String>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Serve the run live to Foxglove (its WebSocket protocol) on ADDR, default 127.0.0.1:8765;
    /// an address off the loopback is served with a warning (the stream has no authentication).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::record::live::DEFAULT_ADDR)]
    pub live: Option<String>,
}

/// The arguments of `granflow bench`.
#[derive(Args)]
pub struct BenchArgs {
    /// spheres, dumbbells or ev2.
    #[arg(long, default_value = "spheres")]
    pub deck: String,
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[arg(long, default_value_t = 10_000)]
    pub steps: u64,
    #[arg(long, default_value_t = 1_000)]
    pub warmup: u64,
    /// Directory of LAMMPS data files to use instead of the built-in states
    /// (tools/lammps/data/*.data.zst, decompressed once into CACHE/bench-data/).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Also record every 100 steps and run the analyses, into this (new) directory, to
    /// measure what the stream costs.
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// With --record: also serve the stream live (see `granflow run --live`).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::record::live::DEFAULT_ADDR, requires = "record")]
    pub live: Option<String>,
    /// Verlet skin [d] (default: `neighbor.skin`'s, 0.1; with --from, the run's own).
    #[arg(long)]
    pub skin: Option<f64>,
    /// When the Verlet list is rebuilt (`neighbor.rebuild`): "flow" or "displacement"
    /// (LAMMPS's test). Default: the deck's or the run's configuration.
    #[arg(long, value_parser = crate::config::RebuildRule::NAMES.map(|(n, _)| n))]
    pub rebuild: Option<String>,
    /// Where the poured ev2 deck is cached.
    #[arg(long, default_value = "runs/cache")]
    pub cache: PathBuf,
    /// Repeat the deck's state K x K times along x and z (as LAMMPS's `replicate K 1 K`), to
    /// measure how the cost grows with the system: K = 8 is about 750 000 spheres.
    #[arg(long, value_name = "K", default_value_t = 1,
          value_parser = clap::value_parser!(u64).range(1..=crate::setup::tile::MAX_TILE as u64))]
    pub tile: u64,
    /// Time the state of a run instead of a deck: the checkpoint of this run directory (or
    /// checkpoint directory), with the run's own configuration (and --tile, --skin).
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "data")]
    pub from: Option<PathBuf>,
    /// Run every step's contact pass on every thread, without the block chooser (which runs it
    /// on one block where that was measured faster): to measure how the threads scale.
    #[arg(long)]
    pub whole_pool: bool,
    /// Test every listed pair for contact at every step, not only the pairs whose gap the list
    /// may have closed (the near pairs): the same trajectory, to measure what they save.
    #[arg(long)]
    pub all_pairs: bool,
}

/// The arguments of `granflow replay`.
#[derive(Args)]
pub struct ReplayArgs {
    /// The recording (trajectory.mcap) to feed through the analyses, or a run directory: then
    /// every segment of a resumed run (trajectory.mcap, trajectory-from-STEP.mcap, ...) in
    /// order, as one stream.
    pub recording: PathBuf,
    /// Output directory; the analyses go to OUT/analysis/ (must be absent or empty).
    #[arg(long)]
    pub out: PathBuf,
    /// A TOML file whose [analysis] section replaces the recorded run's.
    #[arg(long)]
    pub analysis: Option<PathBuf>,
}

/// The arguments of `granflow export`.
#[derive(Args)]
pub struct ExportArgs {
    /// The recording (.mcap) to export.
    #[arg(value_name = "FILE.mcap")]
    pub recording: PathBuf,
    /// extxyz (one multi-frame trajectory.extxyz, for OVITO and ase) or vtk (one .vtu per frame
    /// and trajectory.pvd, for ParaView).
    #[arg(long)]
    pub format: String,
    /// Output directory (must be absent or empty).
    #[arg(long)]
    pub out: PathBuf,
    /// Every K-th frame of the time window.
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub every: u64,
    /// Start of the time window, step x dt [sqrt(d/g)] (default: the first frame).
    #[arg(long, value_name = "T", allow_negative_numbers = true)]
    pub from: Option<f64>,
    /// End of the time window, step x dt [sqrt(d/g)] (default: the last frame).
    #[arg(long, value_name = "T", allow_negative_numbers = true)]
    pub to: Option<f64>,
    /// Also export the frozen base's spheres, in every frame (species "base").
    #[arg(long)]
    pub base: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// The arguments of `granflow study`.
#[derive(Args)]
pub struct StudyArgs {
    /// EV1-4, VV1-4 or SS1-4.
    pub case: String,
    /// Box sides and layer depth x SCALE (body numbers x SCALE^3), 0 < SCALE <= 1.
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Every duration x this (default SCALE^2).
    #[arg(long)]
    pub time_scale: Option<f64>,
    /// Box side L_x = L_z [d] instead of 20 x SCALE (numbers follow the area).
    #[arg(long = "box")]
    pub box_side: Option<f64>,
    /// Longest run-in of the steady run before averaging [sqrt(d/g)] (replaces the scaled 12000 for SS, 30000 for EV and VV; an existing study keeps the one it recorded); the run-in ends earlier once the flow is steady. A longer one on an existing study continues its steady run if it was not steady by the old one; a shorter one is refused.
    #[arg(long)]
    pub run_in: Option<f64>,
    /// Averaging time of the steady run, in 4 sets [sqrt(d/g)] (replaces the scaled 1000; an existing study keeps the one it recorded). A longer one on an existing study continues its steady run from where it ended, to average that long; a shorter one is refused.
    #[arg(long)]
    pub average: Option<f64>,
    /// Duration of the graded run [sqrt(d/g)] (replaces the scaled 12000 for SS, 30000 for EV and VV; an existing study keeps the one it recorded). A longer one on an existing study continues its graded run from where it ended; a shorter one is refused.
    #[arg(long)]
    pub dynamics: Option<f64>,
    /// Study directory (default runs/study-CASE[-sSCALE]).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores; a step runs its contact pass on one of them where
    /// that was measured faster: small systems, or other jobs holding cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Only one part: "steady" (homogeneous protocol and steady run) or "dynamics" (graded
    /// start and segregation dynamics).
    #[arg(long)]
    pub only: Option<String>,
    /// A frame every this many steps.
    #[arg(long, default_value_t = 1000)]
    pub sample_every: u64,
    /// Seed of the lattices and velocities.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
    /// Run nothing: analyse what the study's stages have recorded so far (an interrupted or
    /// running stage up to its last complete frame) and write the report.
    #[arg(long)]
    pub report_only: bool,
    /// Serve each stage live to Foxglove on ADDR, default 127.0.0.1:8765 (see `granflow run --live`).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = crate::record::live::DEFAULT_ADDR)]
    pub live: Option<String>,
    /// Verlet skin [d] of the stages this command runs (default `neighbor.skin`'s); a resumed
    /// stage takes it from its checkpoint's step on (the same physics, other bits; noted in the
    /// stage's neighbor_changes.csv), and keeps it when resumed again without it.
    #[arg(long)]
    pub skin: Option<f64>,
    /// The list's rebuild rule of the stages this command runs: "flow" or "displacement"; as
    /// --skin.
    #[arg(long, value_parser = crate::config::RebuildRule::NAMES.map(|(n, _)| n))]
    pub rebuild: Option<String>,
}

/// The arguments of `granflow tune`.
#[derive(Args)]
pub struct TuneArgs {
    /// The base TOML configuration.
    #[arg(long, conflicts_with = "preset", required_unless_present = "preset")]
    pub config: Option<PathBuf>,
    /// The base preset (see `granflow presets`).
    #[arg(long)]
    pub preset: Option<String>,
    /// mu, inertial-number or stress-gradient-ratio.
    #[arg(long)]
    pub target: crate::study::tune::Target,
    /// The target response [-].
    #[arg(long)]
    pub value: f64,
    /// The angle bracket [deg].
    #[arg(long, num_args = 2, value_names = ["LO", "HI"], default_values_t = [20.0, 30.0])]
    pub bracket: Vec<f64>,
    /// Simulated duration of each trial [sqrt(d/g)].
    #[arg(long, default_value_t = 100.0)]
    pub duration: f64,
    /// Averaging start of each trial [sqrt(d/g)].
    #[arg(long, default_value_t = 50.0)]
    pub average_from: f64,
    /// Absolute tolerance on the response [-].
    #[arg(long, default_value_t = 0.005)]
    pub tol: f64,
    /// The most trials.
    #[arg(long, default_value_t = 8)]
    pub max_runs: usize,
    /// Output directory (default: the next free runs/tune-NNNN; a previous tune resumes).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Worker threads (default: all cores; a step runs its contact pass on one of them where
    /// that was measured faster: small systems, or other jobs holding cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// `granflow run`.
pub fn run(args: RunArgs) -> Result<()> {
    let RunArgs {
        config,
        preset,
        out,
        resume,
        quiet,
        record,
        live,
        skin,
        rebuild,
        ..
    } = args;
    let list = list_choice(skin, rebuild.as_deref());
    if let Some(r) = &record {
        if r.exists() {
            bail!(
                "--record {}: the file exists (nothing was overwritten)",
                r.display()
            );
        }
    }
    let mut cfg = run_config(config.as_deref(), preset.as_deref())?;
    let builtin = cfg.is_none();
    if resume.is_none() && !list.is_empty() {
        let c = cfg.get_or_insert_with(Config::default);
        list.apply(&mut c.neighbor);
        c.validate()?;
    }
    // checked before the base is poured: a typo in the address costs nothing
    let live = live_view(live.as_deref())?;
    let (out, is_resume) = match resume {
        Some(d) => (d, true),
        None => (
            out.unwrap_or_else(|| run::default_out_dir(std::path::Path::new("runs"))),
            false,
        ),
    };
    run::check_out(&out, is_resume)?;
    let interrupt = interrupt_flag()?;
    let opts = RunOptions {
        out: out.clone(),
        resume: is_resume,
        progress: !quiet,
        stop_after: None,
        stop_below_ke: None,
        interrupt: Some(interrupt),
        list,
    };
    if !is_resume && builtin {
        eprintln!("granflow: no --config given; running the built-in default (800 unit spheres on a 10 x 10 bumpy base at 24 degrees, 5 time units)");
    }
    if is_resume {
        // the lock before any work: a resume of a run still going is refused at once, not
        // after its state is made again (a run killed at step 0 pours its base again)
        run::prepare_out(&out, true)?;
    }
    let mut solver = run::make_solver(cfg, &opts)?;
    if !is_resume {
        run::prepare_out(&out, false)?;
    }
    announce(&solver, &out, record.as_deref());
    let mut consumers = crate::runner::publish::run_consumers_recording_to(
        solver.cfg(),
        &out,
        solver.step_count(),
        record.as_deref(),
    );
    consumers.extend(live);
    let mut publisher = crate::runner::publish::FramePublisher::for_config(consumers, solver.cfg());
    let summary = run::run_solver(&mut solver, &opts, &mut publisher)?;
    print_summary(&summary, &out);
    if summary.interrupted {
        return Err(Interrupted {
            resume: format!("continue with `granflow run --resume {}`", out.display()),
        }
        .into());
    }
    Ok(())
}

/// The list's settings of `--skin` and `--rebuild` (clap has checked the rule's name).
fn list_choice(skin: Option<f64>, rebuild: Option<&str>) -> crate::config::ListChoice {
    crate::config::ListChoice {
        skin,
        rebuild: rebuild.and_then(crate::config::RebuildRule::from_name),
    }
}

/// How the study's stages are driven: progress unless `quiet`, Ctrl-C, the live view.
fn stage_control(quiet: bool, live: Option<&str>) -> Result<crate::study::protocol::StageControl> {
    Ok(crate::study::protocol::StageControl {
        progress: !quiet,
        interrupt: Some(interrupt_flag()?),
        stop_after: None,
        live: live
            .map(crate::record::live::LiveOptions::bind)
            .transpose()?,
        list: crate::config::ListChoice::default(),
    })
}

/// The live-view consumer of `--live ADDR`, if asked for.
pub fn live_view(addr: Option<&str>) -> Result<Option<Box<dyn crate::stream::Consumer>>> {
    let Some(addr) = addr else {
        return Ok(None);
    };
    let opts = crate::record::live::LiveOptions::bind(addr)?;
    Ok(Some(Box::new(crate::record::live::LiveView::new(opts))))
}

/// The configuration of `--config FILE` or `--preset NAME`, validated; `None` for the built-in
/// default.
fn run_config(config: Option<&std::path::Path>, preset: Option<&str>) -> Result<Option<Config>> {
    let cfg = match (config, preset) {
        (Some(p), _) => Some(crate::setup::restart::resolved(Config::from_file(p)?)?),
        (None, Some(name)) => Some(
            crate::study::presets::preset(name)
                .with_context(|| format!("unknown preset {name}; see `granflow presets`"))?
                .config,
        ),
        (None, None) => None,
    };
    if let Some(c) = &cfg {
        c.validate()?;
    }
    Ok(cfg)
}

/// What a run is about to do, on stderr.
fn announce(
    solver: &crate::engine::solver::Solver,
    out: &std::path::Path,
    record: Option<&std::path::Path>,
) {
    let (nb, ns) = solver.counts();
    eprintln!(
        "granflow: {} mobile bodies ({} spheres), {} base bodies, box {} x {}, beta = {} deg, dt = {}, {} steps to t = {}",
        nb,
        ns,
        solver.sys().n_bodies() - nb,
        solver.cfg().chute.lx,
        solver.cfg().chute.lz,
        solver.cfg().chute.angle_deg,
        solver.dt(),
        solver.cfg().steps(),
        solver.cfg().run.duration
    );
    eprintln!("granflow: {}", solver.params().damping().description);
    eprintln!("granflow: writing to {}", out.display());
    if solver.cfg().record.enabled || record.is_some() {
        let path = record.map_or_else(
            || crate::runner::publish::recording_path(out, solver.step_count()),
            std::path::Path::to_path_buf,
        );
        eprintln!(
            "granflow: recording to {} (about {:.1} MB)",
            path.display(),
            crate::runner::publish::recording_estimate(solver) as f64 / 1e6
        );
    }
}

/// "; contact pass on one block in P % of steps" where the block chooser ran any step on one
/// block with several threads (empty otherwise).
fn one_block_share(t: &crate::engine::solver::StageTimers) -> String {
    let all = t.steps_on_one_block + t.steps_on_pool;
    if t.steps_on_pool == 0 || t.steps_on_one_block == 0 {
        return String::new();
    }
    format!(
        "; contact pass on one block in {:.0} % of steps",
        100.0 * t.steps_on_one_block as f64 / all as f64
    )
}

/// The run's closing lines, on stdout.
fn print_summary(summary: &crate::runner::run::RunSummary, out: &std::path::Path) {
    for l in &summary.lines {
        println!("{l}");
    }
    println!(
        "{} steps in {:.1} s: {:.2} M body-steps/s, {:.2} M sphere-steps/s (neighbour {:.1} s, contacts {:.1} s, integration {:.1} s){}{}",
        summary.steps_done,
        summary.wall_s,
        summary.body_steps_per_s / 1e6,
        summary.sphere_steps_per_s / 1e6,
        summary.timers.neighbor,
        summary.timers.contacts,
        summary.timers.integrate,
        one_block_share(&summary.timers),
        if summary.interrupted { "; interrupted" } else { "" }
    );
    println!("outputs in {}", out.display());
}

/// `granflow bench`.
pub fn bench(args: BenchArgs) -> Result<()> {
    let BenchArgs {
        deck,
        threads,
        steps,
        warmup,
        data,
        cache,
        skin,
        rebuild,
        record,
        live,
        tile,
        whole_pool,
        all_pairs,
        from,
    } = args;
    let live = live_view(live.as_deref())?;
    let data = crate::app::bench::data_dir(data.as_deref(), &cache)?;
    // with --record, a frame every 100 steps
    let sample_every = record.as_ref().map(|_| 100);
    let tile = tile as usize;
    let list = list_choice(skin, rebuild.as_deref());
    let (deck, mut solver) = match &from {
        Some(dir) => (
            format!("from {}", dir.display()),
            crate::app::bench::tiled(
                crate::app::bench::checkpoint_solver(dir, list, sample_every)?,
                tile,
            )?,
        ),
        None => {
            let s = crate::app::bench::deck_solver(&deck, &data, &cache, list, sample_every, tile)?;
            (deck, s)
        }
    };
    if whole_pool {
        let pool = crate::engine::blocks::BlockChooser::whole_pool(threads);
        solver.set_block_chooser(pool);
    }
    solver.set_all_pairs(all_pairs);
    let r = match &record {
        None => crate::app::bench::bench(&deck, &mut solver, warmup, steps, None)?,
        Some(dir) => {
            run::prepare_out(dir, false)?;
            let mut consumers = crate::runner::publish::run_consumers(solver.cfg(), dir, 0);
            consumers.extend(live);
            let mut publisher = crate::runner::publish::FramePublisher::new(consumers, 100)
                .with_thermo_every(solver.cfg().run.thermo_every);
            let mut r =
                crate::app::bench::bench(&deck, &mut solver, warmup, steps, Some(&mut publisher))?;
            r.publish_wait_s = publisher.publish_wait_s();
            r
        }
    };
    let r = crate::app::bench::BenchResult { tile, ..r };
    eprintln!(
        "{}: {:.2} M body-steps/s, {:.2} M sphere-steps/s on {} thread(s)",
        deck,
        r.body_steps_per_s / 1e6,
        r.sphere_steps_per_s / 1e6,
        threads
    );
    println!("{}", serde_json::to_string(&r)?);
    Ok(())
}

/// `granflow replay`.
pub fn replay(args: ReplayArgs) -> Result<()> {
    let ReplayArgs {
        recording,
        out,
        analysis,
    } = args;
    run::prepare_out(&out, false)?;
    // a run directory: all its segments (a resumed run) as one stream
    let (paths, from) = if recording.is_dir() {
        crate::study::protocol::recording_segments(&recording)
    } else {
        (vec![recording.clone()], vec![])
    };
    let rec = crate::record::open(&paths[0])?;
    let mut cfg = Config::from_toml(&rec.header().config_toml)
        .context("the recording's embedded configuration")?;
    if let Some(p) = analysis {
        let text =
            std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
        #[derive(serde::Deserialize)]
        struct OnlyAnalysis {
            #[serde(default)]
            analysis: crate::analysis::settings::AnalysisConfig,
        }
        let parsed: OnlyAnalysis =
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))?;
        parsed
            .analysis
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: [analysis] {e}", p.display()))?;
        cfg.analysis = parsed.analysis;
    }
    drop(rec);
    let consumers = crate::runner::publish::replay_consumers(&cfg, &out);
    if paths.len() > 1 {
        eprintln!(
            "granflow: replaying {} segments of {}",
            paths.len(),
            recording.display()
        );
    }
    let report = crate::record::replay_segments(&paths, &from, consumers)?;
    for w in &report.warnings {
        eprintln!("warning: {w}");
    }
    println!("{}", report.hub);
    Ok(())
}

/// `granflow export`: the recording's frames as extended XYZ or VTK files; the summary (and
/// the recording's warnings) on stdout.
pub fn export(args: ExportArgs) -> Result<()> {
    use crate::record::export::{ExportFormat, ExportOptions};
    let format: ExportFormat = args.format.parse()?;
    let opts = ExportOptions {
        every: args.every,
        from: args.from,
        to: args.to,
        base: args.base,
        progress: !args.quiet,
        ..ExportOptions::new(format, &args.out)
    };
    let summary = crate::record::export::export(&args.recording, &opts)?;
    print!("{summary}");
    Ok(())
}

/// `granflow study`.
pub fn study(args: StudyArgs) -> Result<()> {
    let StudyArgs {
        case,
        scale,
        time_scale,
        box_side,
        run_in,
        average,
        dynamics,
        out,
        only,
        sample_every,
        seed,
        quiet,
        report_only,
        live,
        skin,
        rebuild,
        ..
    } = args;
    use crate::study::case::{run_study, Parts, StudyOptions};
    let out = out.unwrap_or_else(|| {
        let name = if scale == 1.0 {
            format!("study-{}", case.to_ascii_uppercase())
        } else {
            format!("study-{}-s{scale}", case.to_ascii_uppercase())
        };
        PathBuf::from("runs").join(name)
    });
    let mut opts = StudyOptions::new(&case, &out);
    opts.scale = scale;
    opts.time_scale = time_scale;
    opts.box_side = box_side;
    opts.steady_run_in = run_in;
    opts.steady_average = average;
    opts.dynamics = dynamics;
    opts.sample_every = sample_every;
    opts.seed = seed;
    opts.report_only = report_only;
    opts.parts = match only.as_deref() {
        None => Parts {
            steady: true,
            dynamics: true,
        },
        Some("steady") => Parts {
            steady: true,
            dynamics: false,
        },
        Some("dynamics") => Parts {
            steady: false,
            dynamics: true,
        },
        Some(o) => bail!("--only {o}: allowed \"steady\" or \"dynamics\""),
    };
    let mut ctl = stage_control(quiet, live.as_deref())?;
    ctl.list = list_choice(skin, rebuild.as_deref());
    eprintln!(
        "granflow: study {} in {}",
        case.to_ascii_uppercase(),
        out.display()
    );
    if let Ok((cfg, _)) = crate::study::case::case_config(&opts) {
        let longest = crate::study::case::with_recorded_durations(&opts).longest_time();
        let n: usize = cfg.species.iter().map(|s| s.count).sum();
        eprintln!(
            "granflow: {n} bodies in a {} x {} box; at most {longest:.0} time units ({:.2e} steps) in the stages it runs",
            cfg.chute.lx,
            cfg.chute.lz,
            longest / cfg.run.dt
        );
    }
    let summary = run_study(&opts, &ctl)?;
    print!("{}", crate::study::case::summary_markdown(&summary));
    println!("report in {}", out.join("report").display());
    Ok(())
}

/// `granflow tune`.
pub fn tune(args: TuneArgs) -> Result<()> {
    let TuneArgs {
        config,
        preset,
        target,
        value,
        bracket,
        duration,
        average_from,
        tol,
        max_runs,
        out,
        quiet,
        ..
    } = args;
    use crate::study::tune;
    let base = tune::base_config(preset.as_deref(), config.as_deref())?;
    let s = tune::TuneSettings {
        target,
        value,
        bracket: (bracket[0], bracket[1]),
        duration,
        average_from,
        tol,
        angle_tol: tune::ANGLE_TOL_DEG,
        max_runs,
    };
    let out = out.unwrap_or_else(|| tune::default_out_dir(std::path::Path::new("runs")));
    eprintln!(
        "granflow tune: {target} = {value} in [{}, {}] deg, writing to {}",
        s.bracket.0,
        s.bracket.1,
        out.display()
    );
    let r = tune::tune(&base, &s, &out, !quiet, &mut |t| println!("{t}"))?;
    println!(
        "beta = {:.4} deg: {target} = {:.5} (target {value}), converged {}, {} runs ({})",
        r.angle_deg,
        r.value,
        r.converged,
        r.runs,
        r.stop.as_str()
    );
    Ok(())
}
