//! `recal simulate --outliers FRACTION:SIZE`: gross outliers in method 1
//! and in method 2 (PnP).
//!
//! Each trial takes the setting's noisy points (forward kinematics of the
//! noisy joint readings, as every trial does; for the camera, the true
//! points' images plus the image noise), then corrupts
//! `round(FRACTION · N)` of the pairs chosen at random: their E_b point
//! moves by a random direction times a length uniform in [SIZE/2, SIZE] mm
//! (a probe touching the wrong spot; "gross" means at least half of SIZE),
//! or for the camera their image point by [SIZE/2, SIZE] px (a detection
//! on the wrong spot). The *clean-data fit* is least squares (PnP) on the
//! uncorrupted pairs (the weighted fit with `--known-noise`, which gives
//! the robust estimator the setting's noise as its noise model, as `noise`
//! does in an estimate request: each pair or image point is then judged in
//! σ of its own covariance and the fit on the inliers is the weighted
//! one). The report gives, for the chosen estimator, how often the
//! reported outlier set was exactly the corrupted one (robust only) and
//! the RMS over trials of the position and rotation difference to the
//! clean-data fit; least squares on all pairs is always reported beside
//! it for contrast.

use std::io::Write;

use nalgebra::{Vector2, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::montecarlo::{self, EstimatorKind, Method, Setting};
use super::SimError;
use crate::core::calib::{robust, weighted};
use crate::core::pose::Pose;

/// `FRACTION:SIZE`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OutlierSpec {
    /// Share of the pairs corrupted, in [0, 0.5).
    pub fraction: f64,
    /// Largest displacement (mm), > 0.
    pub size: f64,
}

impl std::str::FromStr for OutlierSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || {
            format!("--outliers {s:?}: expected FRACTION:SIZE, e.g. 0.2:20 (a share in [0, 0.5) and mm > 0)")
        };
        let (f, z) = s.split_once(':').ok_or_else(bad)?;
        let fraction: f64 = f.trim().parse().map_err(|_| bad())?;
        let size: f64 = z.trim().parse().map_err(|_| bad())?;
        if !(fraction.is_finite()
            && (0.0..0.5).contains(&fraction)
            && size.is_finite()
            && size > 0.0)
        {
            return Err(bad());
        }
        Ok(OutlierSpec { fraction, size })
    }
}

/// RMS of the difference to the clean-data fit.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Difference {
    /// RMS over trials of `|P − P_clean|` (mm).
    pub position_rms: f64,
    /// RMS over trials of the angle of `Rᵀ R_clean` (rad).
    pub rotation_rms: f64,
    /// Largest `|P − P_clean|` (mm).
    pub position_max: f64,
}

/// What `--outliers` reports.
#[derive(Debug, Clone, Serialize)]
pub struct OutlierReport {
    pub scenario: String,
    pub estimator: EstimatorKind,
    pub noise: String,
    /// Whether the robust estimator was given the noise model
    /// (`--known-noise`); the clean-data fit is then the weighted one.
    pub known_noise: bool,
    pub points: usize,
    pub trials: usize,
    pub seed: u64,
    pub fraction: f64,
    /// Internal: the largest displacement of an E_b point (mm).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub size_mm: Option<f64>,
    /// Camera: the largest displacement of an image point (px).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub size_px: Option<f64>,
    /// Pairs corrupted per trial.
    pub corrupted: usize,
    /// Trials where an estimator failed (with the first message).
    pub failed_trials: usize,
    pub first_failure: Option<String>,
    /// Robust: trials whose outlier set was exactly the corrupted one.
    pub exact_recoveries: Option<usize>,
    /// Robust: corrupted pairs not flagged, over all trials.
    pub missed: Option<usize>,
    /// Robust: clean pairs flagged, over all trials.
    pub false_alarms: Option<usize>,
    /// The chosen estimator against the clean-data fit.
    pub estimator_vs_clean: Option<Difference>,
    /// Least squares on all pairs against the clean-data fit.
    pub least_squares_vs_clean: Option<Difference>,
}

fn summary(d: &[(f64, f64)]) -> Option<Difference> {
    (!d.is_empty()).then(|| {
        let n = d.len() as f64;
        Difference {
            position_rms: (d.iter().map(|x| x.0 * x.0).sum::<f64>() / n).sqrt(),
            rotation_rms: (d.iter().map(|x| x.1 * x.1).sum::<f64>() / n).sqrt(),
            position_max: d.iter().map(|x| x.0).fold(0.0, f64::max),
        }
    })
}

fn unit(rng: &mut ChaCha8Rng) -> Vector3<f64> {
    let z: f64 = rng.gen_range(-1.0..1.0);
    let t: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
    let r = (1.0 - z * z).sqrt();
    Vector3::new(r * t.cos(), r * t.sin(), z)
}

/// One trial's outcome: the corrupted pairs, what the robust estimator
/// flagged (robust only), and the chosen estimator's and least squares'
/// difference to the clean-data fit (mm, rad).
struct TrialOutcome {
    bad: Vec<usize>,
    found: Option<Vec<usize>>,
    chosen: (f64, f64),
    all_ls: (f64, f64),
}

/// The pairs trial `k` corrupts (ascending) and the random source that
/// then draws their displacements.
fn corrupt(setting: &Setting, k: usize, corrupted: usize) -> (Vec<usize>, ChaCha8Rng) {
    let n = setting.points;
    let mut rng = ChaCha8Rng::seed_from_u64(setting.seed ^ 0x07_1e55);
    rng.set_stream(k as u64);
    let mut order: Vec<usize> = (0..n).collect();
    for i in 0..corrupted {
        let j = rng.gen_range(i..n);
        order.swap(i, j);
    }
    let mut bad: Vec<usize> = order[..corrupted].to_vec();
    bad.sort_unstable();
    (bad, rng)
}

/// One outlier experiment: its setting and corruption, `corrupted` pairs
/// per trial.
struct Experiment<'s, 'a> {
    setting: &'s Setting<'a>,
    spec: OutlierSpec,
    corrupted: usize,
    known_noise: bool,
}

impl Experiment<'_, '_> {
    fn robust(&self) -> bool {
        self.setting.estimator == EstimatorKind::Robust
    }

    /// Method 1: the E_b points of the corrupted pairs move by SIZE/2..SIZE mm.
    fn internal_trial(&self, k: usize) -> Result<TrialOutcome, String> {
        let (setting, spec, known_noise) = (self.setting, self.spec, self.known_noise);
        let (n, robust) = (setting.points, self.robust());
        // without the noise model the robust estimator still gets the
        // covariances' shape from the readings, as a session does
        let ((mut o, c), covs) = montecarlo::noisy_points(setting, k, known_noise || robust)
            .map_err(|e| e.to_string())?;
        let (bad, mut rng) = corrupt(setting, k, self.corrupted);
        for &i in &bad {
            let len = rng.gen_range(0.5 * spec.size..=spec.size);
            o[i] += unit(&mut rng) * len;
        }
        let clean_idx: Vec<usize> = (0..n).filter(|i| bad.binary_search(i).is_err()).collect();
        let all: Vec<usize> = (0..n).collect();
        // with the noise model: the pairs with their covariances
        let pairs: Option<Vec<weighted::WeightedPair>> = covs.map(|(co, cc)| {
            (0..n)
                .map(|i| weighted::WeightedPair {
                    original: o[i],
                    original_cov: co[i],
                    current: c[i],
                    current_cov: cc[i],
                })
                .collect()
        });
        let run = || -> crate::core::Result<_> {
            let clean = match (&pairs, known_noise) {
                (Some(p), true) => montecarlo::weighted_on(p, &clean_idx)?,
                _ => montecarlo::least_squares_on(&o, &c, &clean_idx)?,
            };
            let all_ls = montecarlo::least_squares_on(&o, &c, &all)?;
            let chosen = match (&pairs, robust, known_noise) {
                (Some(p), true, true) => Some(montecarlo::robust_weighted_report(p, &o, &c)?),
                (Some(p), true, false) => Some(montecarlo::robust_shaped_report(p, &o, &c)?),
                (None, true, _) => Some(montecarlo::robust_pairs_report(&o, &c)?),
                _ => None,
            };
            Ok((clean, all_ls, chosen))
        };
        let (clean, all_ls, chosen) = run().map_err(|e| e.to_string())?;
        Ok(outcome(bad, &clean, &all_ls, chosen))
    }

    /// Method 2 (PnP): the images of the corrupted points move by
    /// SIZE/2..SIZE px in a random direction (a detection on the wrong spot).
    fn camera_trial(&self, k: usize) -> Result<TrialOutcome, String> {
        let (setting, spec, known_noise) = (self.setting, self.spec, self.known_noise);
        let (n, robust) = (setting.points, self.robust());
        let cam = setting
            .scenario
            .camera
            .as_ref()
            .ok_or("--outliers: the scenario has no camera")?;
        let with_covariances = known_noise && setting.noise.joints.sigma() > 0.0;
        let mut pts = montecarlo::noisy_images(setting, k, with_covariances)?;
        let (bad, mut rng) = corrupt(setting, k, self.corrupted);
        for &i in &bad {
            let len = rng.gen_range(0.5 * spec.size..=spec.size);
            let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
            pts[i].image += Vector2::new(a.cos(), a.sin()) * len;
        }
        let clean_idx: Vec<usize> = (0..n).filter(|i| bad.binary_search(i).is_err()).collect();
        let all: Vec<usize> = (0..n).collect();
        let sigma = known_noise.then(|| setting.noise.image.sigma());
        let run = || -> crate::core::Result<_> {
            let clean = montecarlo::pnp_on(cam, &pts, &clean_idx, sigma)?;
            let all_ls = montecarlo::pnp_on(cam, &pts, &all, None)?;
            let chosen = if robust {
                Some(montecarlo::robust_images_report(cam, &pts, sigma)?)
            } else {
                None
            };
            Ok((clean, all_ls, chosen))
        };
        let (clean, all_ls, chosen) = run().map_err(|e| e.to_string())?;
        Ok(outcome(bad, &clean, &all_ls, chosen))
    }
}

fn outcome(
    bad: Vec<usize>,
    clean: &Pose,
    all_ls: &Pose,
    chosen: Option<robust::RobustFit<Pose>>,
) -> TrialOutcome {
    let all_ls = all_ls.distance(clean);
    match chosen {
        Some(r) => TrialOutcome {
            bad,
            found: Some(r.outliers.iter().map(|x| x.index).collect()),
            chosen: r.model.distance(clean),
            all_ls,
        },
        None => TrialOutcome {
            bad,
            found: None,
            chosen: all_ls,
            all_ls,
        },
    }
}

/// Runs the outlier experiment of a validated setting (methods internal
/// and camera).
pub fn simulate(
    setting: &Setting,
    spec: OutlierSpec,
    noise_label: &str,
    known_noise: bool,
) -> Result<OutlierReport, SimError> {
    let camera = match setting.method {
        Method::Internal => false,
        Method::Camera => true,
        _ => {
            return Err(SimError::Invalid(
                "--outliers: only for --method internal or camera".into(),
            ))
        }
    };
    if !matches!(
        setting.estimator,
        EstimatorKind::LeastSquares | EstimatorKind::Robust
    ) {
        return Err(SimError::Invalid(
            "--outliers: use --estimator robust or least-squares".into(),
        ));
    }
    if known_noise && setting.estimator != EstimatorKind::Robust {
        return Err(SimError::Invalid(
            "--known-noise: only with --estimator robust".into(),
        ));
    }
    if known_noise && !camera && setting.noise.joints.sigma() <= 0.0 {
        return Err(SimError::Invalid(
            "--known-noise: the joint noise must not be zero (every weight would be singular)"
                .into(),
        ));
    }
    if known_noise && camera && setting.noise.image.sigma() <= 0.0 {
        return Err(SimError::Invalid(
            "--known-noise: the image noise must not be zero (the camera's noise model is the image noise, px)"
                .into(),
        ));
    }
    let n = setting.points;
    let corrupted = (spec.fraction * n as f64).round() as usize;
    let robust = setting.estimator == EstimatorKind::Robust;
    let (mut exact, mut missed, mut false_alarms) = (0, 0, 0);
    let (mut est, mut ls) = (Vec::new(), Vec::new());
    let (mut failed, mut first_failure) = (0, None);
    let experiment = Experiment {
        setting,
        spec,
        corrupted,
        known_noise,
    };
    for k in 0..setting.trials {
        let trial = if camera {
            experiment.camera_trial(k)
        } else {
            experiment.internal_trial(k)
        };
        match trial {
            Ok(t) => {
                ls.push(t.all_ls);
                est.push(t.chosen);
                if let Some(found) = t.found {
                    if found == t.bad {
                        exact += 1;
                    }
                    missed += t.bad.iter().filter(|i| !found.contains(i)).count();
                    false_alarms += found.iter().filter(|i| !t.bad.contains(i)).count();
                }
            }
            Err(e) => {
                failed += 1;
                first_failure.get_or_insert(e);
            }
        }
    }
    Ok(OutlierReport {
        scenario: setting.scenario.name.clone(),
        estimator: setting.estimator,
        noise: noise_label.to_string(),
        known_noise,
        points: n,
        trials: setting.trials,
        seed: setting.seed,
        fraction: spec.fraction,
        size_mm: (!camera).then_some(spec.size),
        size_px: camera.then_some(spec.size),
        corrupted,
        failed_trials: failed,
        first_failure,
        exact_recoveries: robust.then_some(exact),
        missed: robust.then_some(missed),
        false_alarms: robust.then_some(false_alarms),
        estimator_vs_clean: summary(&est),
        least_squares_vs_clean: summary(&ls),
    })
}

/// The human-readable form.
pub fn write_table(r: &OutlierReport, out: &mut dyn Write) -> std::io::Result<()> {
    let (size, unit) = match (r.size_mm, r.size_px) {
        (Some(s), _) => (s, "mm"),
        (None, s) => (s.unwrap_or(0.0), "px"),
    };
    writeln!(
        out,
        "scenario {}  estimator {:?}{}  noise {}  N = {}  outliers {} of {} (displaced {}..{} {})  trials {}  seed {}",
        r.scenario,
        r.estimator,
        if r.known_noise {
            " (given the noise model)"
        } else {
            ""
        },
        r.noise,
        r.points,
        r.corrupted,
        r.points,
        size / 2.0,
        size,
        unit,
        r.trials,
        r.seed
    )?;
    if let Some(e) = r.exact_recoveries {
        writeln!(
            out,
            "outlier set recovered exactly: {e} of {} trials ({:.1}%)  missed {}  false alarms {}",
            r.trials - r.failed_trials,
            100.0 * e as f64 / (r.trials - r.failed_trials).max(1) as f64,
            r.missed.unwrap_or(0),
            r.false_alarms.unwrap_or(0)
        )?;
    }
    writeln!(out, "failed trials {}", r.failed_trials)?;
    if let Some(f) = &r.first_failure {
        writeln!(out, "first failure: {f}")?;
    }
    for (name, d) in [
        ("estimator vs clean-data fit", &r.estimator_vs_clean),
        ("least squares (all) vs clean", &r.least_squares_vs_clean),
    ] {
        if let Some(d) = d {
            writeln!(
                out,
                "{name:<30} position rms {:.4e} mm (max {:.4e})  rotation rms {:.4e} rad",
                d.position_rms, d.position_max, d.rotation_rms
            )?;
        }
    }
    Ok(())
}
