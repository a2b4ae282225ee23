//! Noise models of `recal simulate` (SPEC §9), parsed from strings:
//!
//! - `thesis`: joint noise `(2π/600)·U[0,1)` rad, image noise `U[0,1)` px,
//!   as the thesis' MATLAB `rand` (uniform on [0, 1), so **not zero-mean**);
//! - `uniform:A`: zero-mean uniform of width `A`, `A·(U[0,1) − ½)`, rad on
//!   every joint and px on image points;
//! - `gaussian:SIGMA`: `N(0, SIGMA²)`, rad on every joint and px on image
//!   points;
//! - `none`: no noise.
//!
//! Each distribution knows its mean and standard deviation, used by the
//! weighted estimator (σ) and by the known-mean correction (mean).

use std::f64::consts::PI;
use std::str::FromStr;

use rand::Rng;
use rand_distr::StandardNormal;

/// A scalar noise distribution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Distribution {
    /// Always 0.
    Zero,
    /// `amplitude · U[0,1)`: mean `amplitude/2`, σ `amplitude/√12`.
    Uniform01 { amplitude: f64 },
    /// `width · (U[0,1) − ½)`: mean 0, σ `width/√12`.
    Centered { width: f64 },
    /// `N(0, sigma²)`.
    Gaussian { sigma: f64 },
}

impl Distribution {
    /// One draw.
    #[inline]
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> f64 {
        match *self {
            Distribution::Zero => 0.0,
            Distribution::Uniform01 { amplitude } => amplitude * rng.gen::<f64>(),
            Distribution::Centered { width } => width * (rng.gen::<f64>() - 0.5),
            Distribution::Gaussian { sigma } => sigma * rng.sample::<f64, _>(StandardNormal),
        }
    }

    /// Mean of a draw.
    pub fn mean(&self) -> f64 {
        match *self {
            Distribution::Uniform01 { amplitude } => 0.5 * amplitude,
            _ => 0.0,
        }
    }

    /// Standard deviation of a draw.
    pub fn sigma(&self) -> f64 {
        match *self {
            Distribution::Zero => 0.0,
            Distribution::Uniform01 { amplitude } => amplitude / 12f64.sqrt(),
            Distribution::Centered { width } => width / 12f64.sqrt(),
            Distribution::Gaussian { sigma } => sigma,
        }
    }

    /// Whether the draws are Gaussian (the Cramér–Rao bound is then exact;
    /// otherwise it is the bound of the Gaussian with the same covariance,
    /// i.e. the best any estimator using second moments only can do).
    pub fn is_gaussian(&self) -> bool {
        matches!(self, Distribution::Gaussian { .. } | Distribution::Zero)
    }
}

/// Joint (rad, or mm for prismatic joints) and image (px) noise.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseModel {
    /// The string it was parsed from, normalised.
    pub label: String,
    /// Added to every joint reading of both frames.
    pub joints: Distribution,
    /// Added to both coordinates of every image point.
    pub image: Distribution,
}

/// Joint noise amplitude of the thesis: `2π/600` rad.
pub const THESIS_JOINT_AMPLITUDE: f64 = 2.0 * PI / 600.0;

fn parse_value(kind: &str, text: &str) -> Result<f64, String> {
    let v: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("noise `{kind}:{text}`: `{text}` is not a number"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!(
            "noise `{kind}:{text}`: must be a finite number >= 0"
        ));
    }
    Ok(v)
}

impl FromStr for NoiseModel {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        let (kind, value) = match s.split_once(':') {
            Some((k, v)) => (k.trim().to_ascii_lowercase(), Some(v)),
            None => (s.to_ascii_lowercase(), None),
        };
        let (joints, image) = match (kind.as_str(), value) {
            ("thesis", None) => (
                Distribution::Uniform01 {
                    amplitude: THESIS_JOINT_AMPLITUDE,
                },
                Distribution::Uniform01 { amplitude: 1.0 },
            ),
            ("none", None) => (Distribution::Zero, Distribution::Zero),
            ("uniform", Some(v)) => {
                let width = parse_value("uniform", v)?;
                (
                    Distribution::Centered { width },
                    Distribution::Centered { width },
                )
            }
            ("gaussian", Some(v)) => {
                let sigma = parse_value("gaussian", v)?;
                (
                    Distribution::Gaussian { sigma },
                    Distribution::Gaussian { sigma },
                )
            }
            ("uniform" | "gaussian", None) => {
                return Err(format!("noise `{s}`: give a value, e.g. `{kind}:0.003`"))
            }
            ("thesis" | "none", Some(_)) => {
                return Err(format!("noise `{s}`: `{kind}` takes no value"))
            }
            _ => {
                return Err(format!(
                "noise `{s}`: unknown model; use `thesis`, `none`, `uniform:A` or `gaussian:SIGMA`"
            ))
            }
        };
        Ok(NoiseModel {
            label: s.to_ascii_lowercase(),
            joints,
            image,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn parses_the_models() {
        let t: NoiseModel = "thesis".parse().unwrap();
        assert_eq!(t.joints.mean(), THESIS_JOINT_AMPLITUDE / 2.0);
        assert_eq!(t.image.mean(), 0.5);
        let g: NoiseModel = "gaussian:0.003".parse().unwrap();
        assert_eq!(g.joints, Distribution::Gaussian { sigma: 0.003 });
        let u: NoiseModel = " Uniform:0.2 ".parse().unwrap();
        assert_eq!(u.joints, Distribution::Centered { width: 0.2 });
        assert!((u.joints.sigma() - 0.2 / 12f64.sqrt()).abs() < 1e-15);
        for bad in [
            "gauss:1",
            "gaussian",
            "gaussian:x",
            "gaussian:-1",
            "uniform:nan",
            "thesis:2",
            "",
        ] {
            assert!(bad.parse::<NoiseModel>().is_err(), "{bad}");
        }
    }

    #[test]
    fn moments_match_the_samples() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for d in [
            Distribution::Uniform01 { amplitude: 2.0 },
            Distribution::Centered { width: 3.0 },
            Distribution::Gaussian { sigma: 0.5 },
        ] {
            let n = 200_000;
            let xs: Vec<f64> = (0..n).map(|_| d.sample(&mut rng)).collect();
            let m = xs.iter().sum::<f64>() / n as f64;
            let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64;
            // 5 standard errors of the mean and of the variance
            assert!(
                (m - d.mean()).abs() < 5.0 * d.sigma() / (n as f64).sqrt(),
                "{d:?} {m}"
            );
            assert!((v.sqrt() - d.sigma()).abs() < 0.01 * d.sigma(), "{d:?} {v}");
        }
    }
}
