//! `recal simulate`: the thesis' simulation (SPEC §9) as a seeded Monte
//! Carlo. Lengths in mm, angles in rad, image points in px.
//!
//! - [`scenario`]: the built-in `thesis` scenario or a JSON file (robot,
//!   grid, true T_bb1, camera, noise-free joint readings);
//! - [`noise`]: `thesis`, `uniform:A`, `gaussian:SIGMA`, `none`;
//! - [`montecarlo`]: the trials, their statistics and the Cramér–Rao bound
//!   of the setting ([`crate::core::calib::weighted`]);
//! - [`run`]: flags in, a table or one JSON object out.
//!
//! Each run reports, over the trials the estimator accepted, the position
//! error `|P_est − P_true|` (mm), the rotation error (angle of
//! `R_estᵀ R_true`, rad), the ZYZ angle errors, the per-axis position
//! errors and the RMS error at the grid points, each as RMS, mean, median,
//! 95th percentile and maximum, beside the bound. A subset that is
//! degenerate on the nominal grid (the thesis' collinear N = 3) is reported
//! as degenerate, with the count of trials the estimator refused, and no
//! error figures.

pub mod montecarlo;
pub mod noise;
pub mod outliers;
pub mod scenario;
pub mod stats;

use std::io::{IsTerminal, Write};

use serde::Serialize;
use thiserror::Error;

pub use montecarlo::{Bound, ErrorStats, EstimatorKind, Method, Setting, Trial};
pub use noise::NoiseModel;
pub use scenario::Scenario;

use crate::core::calib::points;

/// Errors of `recal simulate`.
#[derive(Debug, Error)]
pub enum SimError {
    /// A flag or the scenario is invalid; the message says which and why.
    #[error("{0}")]
    Invalid(String),
    /// The scenario file could not be read.
    #[error("scenario {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    /// Writing the output failed.
    #[error("output: {0}")]
    Output(#[from] std::io::Error),
    /// Serialising the JSON output failed.
    #[error("output: {0}")]
    Json(#[from] serde_json::Error),
}

/// Output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Table,
    Json,
}

/// Flags of `recal simulate`.
#[derive(Debug, Clone, clap::Args)]
pub struct SimulateArgs {
    /// `thesis` (built in) or the path of a scenario JSON file.
    #[arg(long, default_value = "thesis")]
    pub scenario: String,
    /// Calibration method.
    #[arg(long, value_enum, default_value_t = Method::Internal)]
    pub method: Method,
    /// Noise model: `thesis` ((2π/600)·U[0,1) rad on joints, U[0,1) px on
    /// images), `uniform:A` (zero-mean, width A), `gaussian:SIGMA` (rad on
    /// every joint and px on image points), `none`.
    #[arg(long, default_value = "thesis")]
    pub noise: String,
    /// Image noise (px) if it should differ from `--noise`'s (same syntax).
    #[arg(long)]
    pub image_noise: Option<String>,
    /// Use the first N grid points (the thesis' subsets 18, 10, 5, 3);
    /// all by default.
    #[arg(long)]
    pub points: Option<usize>,
    /// Number of Monte Carlo trials.
    #[arg(long, default_value_t = 1000)]
    pub trials: usize,
    /// Estimator: the thesis' unweighted least squares or the weighted
    /// maximum likelihood.
    #[arg(long, value_enum, default_value_t = EstimatorKind::LeastSquares)]
    pub estimator: EstimatorKind,
    /// Subtract the noise's known mean from every reading (the thesis'
    /// U[0,1) noise is not zero-mean).
    #[arg(long)]
    pub known_mean: bool,
    /// Seed of the random streams (same seed, same numbers).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output format.
    #[arg(long, value_enum, default_value_t = Format::Table)]
    pub format: Format,
    /// Include every trial's position and rotation errors in the JSON.
    #[arg(long)]
    pub samples: bool,
    /// Worker threads (0: up to 2, as the machine allows). The numbers do
    /// not depend on it.
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Gross outliers `FRACTION:SIZE` (e.g. `0.2:20`: 20% of the pairs
    /// displaced by SIZE/2 to SIZE mm, or for method camera their image
    /// points by SIZE/2 to SIZE px); reports the outlier sets recovered
    /// and the error against the clean-data fit (methods internal and
    /// camera).
    #[arg(long)]
    pub outliers: Option<String>,
    /// With `--outliers` and `--estimator robust`: give the robust
    /// estimator the setting's noise as its noise model (as `noise` in an
    /// estimate request: the joint noise, and for method camera the image
    /// noise too): each pair or image point is judged in σ of its own
    /// covariance, the fit on the inliers (and the clean-data fit) is the
    /// weighted one.
    #[arg(long)]
    pub known_noise: bool,
}

impl Default for SimulateArgs {
    fn default() -> Self {
        Self {
            scenario: "thesis".into(),
            method: Method::Internal,
            noise: "thesis".into(),
            image_noise: None,
            points: None,
            trials: 1000,
            estimator: EstimatorKind::LeastSquares,
            known_mean: false,
            seed: 1,
            format: Format::Table,
            samples: false,
            threads: 0,
            outliers: None,
            known_noise: false,
        }
    }
}

/// Per-trial errors, when asked for.
#[derive(Debug, Clone, Serialize)]
pub struct Samples {
    /// `|P_est − P_true|` (mm) per accepted trial, in trial order.
    pub position: Vec<f64>,
    /// Rotation angle error (rad) per accepted trial.
    pub rotation: Vec<f64>,
    /// Grid RMS error (mm) per accepted trial.
    pub grid: Vec<f64>,
}

/// The result of one setting: what `--format json` prints.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub scenario: String,
    pub method: Method,
    pub estimator: EstimatorKind,
    pub noise: String,
    pub image_noise: String,
    pub known_mean: bool,
    pub points: usize,
    pub trials: usize,
    pub seed: u64,
    /// The nominal subset does not determine T_bb1 (e.g. collinear).
    pub degenerate: bool,
    pub degenerate_reason: Option<String>,
    /// Trials the estimator refused as degenerate.
    pub rejected_trials: usize,
    /// Trials that failed otherwise (with the first message).
    pub failed_trials: usize,
    pub first_failure: Option<String>,
    pub accepted_trials: usize,
    /// Accepted trials whose iteration hit its cap.
    pub not_converged: usize,
    /// RMS of `|P_est − P_true|` (mm); null when degenerate.
    pub position_rms: Option<f64>,
    /// RMS rotation angle error (rad); null when degenerate.
    pub rotation_rms: Option<f64>,
    pub errors: Option<ErrorStats>,
    /// Cramér–Rao bound (same units); null when the data do not determine
    /// T_bb1 or the noise is zero.
    pub crlb: Option<Bound>,
    pub crlb_note: Option<String>,
    /// `position_rms / crlb.position`, `rotation_rms / crlb.rotation`.
    pub efficiency: Option<[f64; 2]>,
    /// Largest distance (mm) between the grid as given and forward
    /// kinematics of the noise-free readings.
    pub grid_mismatch_mm: f64,
    pub samples: Option<Samples>,
}

fn invalid(e: impl Into<String>) -> SimError {
    SimError::Invalid(e.into())
}

/// Loads the scenario named by `--scenario`.
pub fn load_scenario(name: &str) -> Result<Scenario, SimError> {
    if name == "thesis" {
        return Scenario::thesis().map_err(invalid);
    }
    let text = std::fs::read_to_string(name).map_err(|source| SimError::Read {
        path: name.into(),
        source,
    })?;
    Scenario::from_json(&text).map_err(|e| invalid(format!("scenario {name}: {e}")))
}

/// Parses the noise flags.
pub fn noise_model(args: &SimulateArgs) -> Result<NoiseModel, SimError> {
    let mut noise: NoiseModel = args.noise.parse().map_err(|e: String| invalid(e))?;
    if let Some(img) = &args.image_noise {
        let im: NoiseModel = img.parse().map_err(|e: String| invalid(e))?;
        noise.image = im.image;
        noise.label = format!("{} (image {})", noise.label, im.label);
    }
    Ok(noise)
}

/// The Monte Carlo setting the flags describe, checked.
fn setting_of<'a>(scenario: &'a Scenario, args: &SimulateArgs) -> Result<Setting<'a>, SimError> {
    let setting = Setting {
        scenario,
        method: args.method,
        estimator: args.estimator,
        noise: noise_model(args)?,
        known_mean: args.known_mean,
        points: args.points.unwrap_or(scenario.len()),
        trials: args.trials,
        seed: args.seed,
    };
    montecarlo::validate(&setting).map_err(invalid)?;
    Ok(setting)
}

/// Runs one setting on a loaded scenario and returns its report;
/// `progress` is called after every trial.
pub fn simulate(
    scenario: &Scenario,
    args: &SimulateArgs,
    threads: usize,
    progress: &(dyn Fn() + Sync),
) -> Result<Report, SimError> {
    let setting = setting_of(scenario, args)?;
    let noise = &setting.noise;
    let image_label = args
        .image_noise
        .clone()
        .unwrap_or_else(|| noise.label.clone());
    let n = setting.points;
    let nominal_o = &scenario.original_points[..n];
    let nominal_c = &scenario.current_points[..n];
    let degenerate_reason = points::check_pairs(nominal_o, nominal_c)
        .err()
        .map(|e| e.to_string());
    let trials = montecarlo::run_trials(&setting, threads, progress);
    let mut ok = Vec::with_capacity(trials.len());
    let (mut rejected, mut failed, mut first_failure) = (0, 0, None);
    for t in &trials {
        match t {
            Trial::Ok(e) => ok.push(*e),
            Trial::Degenerate(_) => rejected += 1,
            Trial::Failed(m) => {
                failed += 1;
                first_failure.get_or_insert_with(|| m.clone());
            }
        }
    }
    let degenerate = degenerate_reason.is_some();
    let (crlb, crlb_note) = match montecarlo::bound(&setting) {
        Ok(b) => {
            let note = (!b.exact).then(|| {
                "the noise is not Gaussian: this is the bound for Gaussian noise of the same covariance".to_string()
            });
            (Some(b), note)
        }
        Err(e) => (None, Some(e)),
    };
    let errors = (!degenerate && !ok.is_empty()).then(|| montecarlo::error_stats(&ok));
    let position_rms = errors.as_ref().map(|e| e.position.rms);
    let rotation_rms = errors.as_ref().map(|e| e.rotation.rms);
    let efficiency = match (&crlb, position_rms, rotation_rms) {
        (Some(b), Some(p), Some(r)) if !degenerate => Some([p / b.position, r / b.rotation]),
        _ => None,
    };
    let samples = (args.samples && !degenerate).then(|| Samples {
        position: ok.iter().map(|t| t.position.norm()).collect(),
        rotation: ok.iter().map(|t| t.rotation.norm()).collect(),
        grid: ok.iter().map(|t| t.grid_rms).collect(),
    });
    Ok(Report {
        scenario: scenario.name.clone(),
        method: args.method,
        estimator: args.estimator,
        noise: args.noise.clone(),
        image_noise: image_label,
        known_mean: args.known_mean,
        points: n,
        trials: args.trials,
        seed: args.seed,
        degenerate,
        degenerate_reason,
        rejected_trials: rejected,
        failed_trials: failed,
        first_failure,
        accepted_trials: ok.len(),
        not_converged: ok.iter().filter(|t| !t.converged).count(),
        position_rms,
        rotation_rms,
        errors,
        crlb: if degenerate { None } else { crlb },
        crlb_note: if degenerate {
            Some("the subset is degenerate: no bound".into())
        } else {
            crlb_note
        },
        efficiency,
        grid_mismatch_mm: scenario.grid_mismatch_mm,
        samples,
    })
}

fn default_threads(requested: usize) -> usize {
    if requested > 0 {
        return requested;
    }
    std::thread::available_parallelism()
        .map(|n| n.get().min(2))
        .unwrap_or(1)
}

/// `recal simulate`: runs the setting given by the flags and writes a table
/// or one JSON object to `out`. A progress bar is drawn on stderr when it is
/// a terminal and the run is long.
pub fn run(args: &SimulateArgs, out: &mut dyn Write) -> Result<(), SimError> {
    let scenario = load_scenario(&args.scenario)?;
    if args.known_noise && args.outliers.is_none() {
        return Err(SimError::Invalid(
            "--known-noise: only with --outliers (the weighted estimator is --estimator weighted)"
                .into(),
        ));
    }
    if let Some(o) = &args.outliers {
        let spec: outliers::OutlierSpec = o.parse().map_err(invalid)?;
        let setting = setting_of(&scenario, args)?;
        let label = match &args.image_noise {
            Some(im) => format!("{}, image {im}", args.noise),
            None => args.noise.clone(),
        };
        let report = outliers::simulate(&setting, spec, &label, args.known_noise)?;
        match args.format {
            Format::Json => {
                serde_json::to_writer_pretty(&mut *out, &report)?;
                writeln!(out)?;
            }
            Format::Table => outliers::write_table(&report, out)?,
        }
        return Ok(());
    }
    let threads = default_threads(args.threads);
    let bar = (std::io::stderr().is_terminal() && args.trials >= 200).then(|| {
        let pb = indicatif::ProgressBar::new(args.trials as u64);
        pb.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} trials {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        pb
    });
    let tick = || {
        if let Some(pb) = &bar {
            pb.inc(1);
        }
    };
    let report = simulate(&scenario, args, threads, &tick);
    if let Some(pb) = &bar {
        pb.finish_and_clear();
    }
    let report = report?;
    match args.format {
        Format::Json => {
            serde_json::to_writer_pretty(&mut *out, &report)?;
            writeln!(out)?;
        }
        Format::Table => write_table(&report, out)?,
    }
    Ok(())
}

/// The human-readable form of a report.
pub fn write_table(r: &Report, out: &mut dyn Write) -> std::io::Result<()> {
    writeln!(
        out,
        "scenario {}  method {:?}  estimator {:?}  noise {}{}  N = {}  trials {}  seed {}",
        r.scenario,
        r.method,
        r.estimator,
        r.noise,
        if r.known_mean {
            " (known mean subtracted)"
        } else {
            ""
        },
        r.points,
        r.trials,
        r.seed
    )?;
    if let Some(reason) = &r.degenerate_reason {
        writeln!(out, "DEGENERATE subset: {reason}")?;
        writeln!(
            out,
            "trials refused by the estimator: {} of {} (the others are not reported: their numbers mean nothing)",
            r.rejected_trials, r.trials
        )?;
        return Ok(());
    }
    writeln!(
        out,
        "accepted {}  refused (degenerate) {}  failed {}  not converged {}",
        r.accepted_trials, r.rejected_trials, r.failed_trials, r.not_converged
    )?;
    if let Some(f) = &r.first_failure {
        writeln!(out, "first failure: {f}")?;
    }
    if let Some(e) = &r.errors {
        writeln!(
            out,
            "{:<22} {:>11} {:>11} {:>11} {:>11} {:>11}",
            "error", "rms", "mean", "median", "p95", "max"
        )?;
        let rows: [(&str, &stats::Summary); 9] = [
            ("position [mm]", &e.position),
            ("rotation [rad]", &e.rotation),
            ("|dPx| [mm]", &e.position_x),
            ("|dPy| [mm]", &e.position_y),
            ("|dPz| [mm]", &e.position_z),
            ("|dphi| [rad]", &e.phi),
            ("|dtheta| [rad]", &e.theta),
            ("|dpsi| [rad]", &e.psi),
            ("grid points [mm]", &e.grid),
        ];
        for (name, s) in rows {
            writeln!(
                out,
                "{name:<22} {:>11.4e} {:>11.4e} {:>11.4e} {:>11.4e} {:>11.4e}",
                s.rms, s.mean, s.median, s.p95, s.max
            )?;
        }
        let b = e.position_bias;
        let rb = e.rotation_bias;
        writeln!(
            out,
            "bias: position [{:.4}, {:.4}, {:.4}] mm, rotation [{:.3e}, {:.3e}, {:.3e}] rad",
            b[0], b[1], b[2], rb[0], rb[1], rb[2]
        )?;
    }
    match &r.crlb {
        Some(b) => {
            write!(
                out,
                "Cramér–Rao bound: position {:.4e} mm, rotation {:.4e} rad",
                b.position, b.rotation
            )?;
            if let Some([p, q]) = r.efficiency {
                write!(out, "  (RMS / bound: {p:.3}, {q:.3})")?;
            }
            writeln!(out)?;
        }
        None => writeln!(out, "Cramér–Rao bound: none")?,
    }
    if let Some(n) = &r.crlb_note {
        writeln!(out, "note: {n}")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests;
