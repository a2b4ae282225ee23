//! The calibration methods, one module each, behind one trait
//! ([`MethodModule`]), and the registry that lists them ([`Method`]).
//!
//! A method decides everything that differs between methods: what a
//! session of it needs at creation, which samples it takes and how they
//! are counted, which estimate options it takes, how its samples become
//! the observations of an estimator, which estimator runs, what the answer
//! holds, and what advice means for it. Nothing outside `session/methods`
//! asks which method a session has: the API, the storage and the other
//! use cases hold a [`Method`] and call it.
//!
//! # Adding a method
//!
//! 1. a file `session/methods/<name>.rs` with a unit struct implementing
//!    [`MethodModule`] (its estimator in `core/calib/`);
//! 2. one line in the [`methods!`] list below: `Variant => module::Struct`.
//!
//! The wire name, the OpenAPI enumeration of methods and the storage of
//! sessions follow from the registry.

use std::collections::BTreeMap;

use super::advice::{Advice, AdviceRequest};
use super::calibration::Estimated;
use super::estimate::EstimateOptions;
use super::{Error, Frame, Result, Sample, SessionSpec};

pub mod camera;
pub mod camera_calibration;
pub mod internal;
pub mod kinematic;
pub mod tcp;
pub mod velocity;

/// How a session's stored counters count its usable points (kept with the
/// session and updated with every batch, see `db::ingest`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Pairing {
    /// A point counts when its latest current sample has an image point
    /// (originals do not matter).
    pub current_image_only: bool,
    /// Size of the session's grid: labels `0..grid_points` have an
    /// original without an original sample.
    pub grid_points: i64,
    /// What counts instead of pairs, for the methods without a current
    /// frame.
    pub originals: Originals,
}

/// What the methods that calibrate the robot itself count (they take
/// samples in the original frame only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Originals {
    /// Pairs of an original and a current sample (the T_bb1 methods).
    #[default]
    Paired,
    /// Every point with an original sample (method `kinematic`).
    Points,
    /// Every original sample, the same label or not (method `tcp`: the
    /// touches of one point share its label).
    Samples,
}

/// One calibration method. Every method is a unit struct implementing
/// this, listed once in [`methods!`].
pub trait MethodModule: Send + Sync + 'static {
    /// The wire name (`internal`, `camera`, ...).
    fn name(&self) -> &'static str;

    /// One line for people (the OpenAPI description of the method).
    fn summary(&self) -> &'static str;

    /// The members of the session-creation request this method needs, each
    /// with the JSON Schema it must meet (`camera` with its `pose`), for
    /// the OpenAPI document; [`MethodModule::check_session`] refuses a
    /// session without them.
    fn needs(&self) -> &'static [(&'static str, &'static str)] {
        &[]
    }

    /// The optional members of the session-creation request that only
    /// some methods take (`refine`): those this method takes. Others'
    /// are refused at creation, and the OpenAPI document says so.
    fn takes(&self) -> &'static [&'static str] {
        &[]
    }

    /// Whether the method takes a camera without a `pose` (it finds the
    /// pose: method `camera-calibration`); the others refuse one.
    fn takes_camera_without_pose(&self) -> bool {
        false
    }

    /// What a session of this method needs at creation (e.g. a camera);
    /// errors name the request field.
    fn check_session(&self, spec: &SessionSpec) -> Result<()> {
        let _ = spec;
        Ok(())
    }

    /// Which of `joints` and `position` a sample gives: exactly one (the
    /// T_bb1 methods); `field` is the sample's JSON path.
    fn check_members(&self, spec: &SessionSpec, field: &str, s: &Sample) -> Result<()> {
        let _ = spec;
        match (&s.joints, &s.position) {
            (None, None) => Err(Error::invalid(
                field,
                "a sample needs `joints` (encoder readings) or `position`",
            )),
            (Some(_), Some(_)) => Err(Error::invalid(
                field,
                "give either `joints` or `position`, not both (both are taken by sessions of method `kinematic` only)",
            )),
            _ => Ok(()),
        }
    }

    /// What this method adds to the common checks of one sample
    /// ([`SessionSpec::check_sample`]); `field` is the sample's JSON path.
    fn check_sample(&self, spec: &SessionSpec, field: &str, s: &Sample) -> Result<()> {
        let _ = spec;
        if s.image.is_some() {
            return Err(Error::invalid(
                format!("{field}.image"),
                "image points are only taken by sessions of method `camera`",
            ));
        }
        Ok(())
    }

    /// Number of points usable by the method among the latest samples of
    /// each point and frame.
    fn count_pairs(&self, spec: &SessionSpec, latest: &BTreeMap<(Frame, i64), &Sample>) -> usize {
        latest
            .keys()
            .filter(|(frame, point)| {
                *frame == Frame::Current
                    && (latest.contains_key(&(Frame::Original, *point))
                        || spec.grid_point(*point).is_some())
            })
            .count()
    }

    /// Number of usable points among all of a session's samples: by
    /// default [`MethodModule::count_pairs`] of the latest of each point
    /// and frame.
    fn count_usable(&self, spec: &SessionSpec, samples: &[Sample]) -> usize {
        self.count_pairs(spec, &spec.latest(samples))
    }

    /// The rule of [`MethodModule::count_pairs`] for the stored counters.
    fn pairing(&self, spec: &SessionSpec) -> Pairing {
        Pairing {
            current_image_only: false,
            grid_points: spec.grid.as_ref().map_or(0, |g| g.len() as i64),
            originals: Originals::Paired,
        }
    }

    /// Whether the estimator takes every sample stored, not only the
    /// latest of each point and frame (the touches of method `tcp` share
    /// one label; the views of one point by several cameras do).
    fn every_sample(&self, spec: &SessionSpec) -> bool {
        let _ = spec;
        false
    }

    /// Whether the method takes a method-specific member of the estimate
    /// request (`camera_estimator`, `velocity`).
    fn takes_option(&self, option: &str) -> bool {
        let _ = option;
        false
    }

    /// Whether the options fit the method; errors name the option.
    fn check_options(&self, opts: &EstimateOptions) -> Result<()>;

    /// Runs the method's estimator on the session's samples: a T_bb1, or
    /// a calibration of the robot or its tool.
    fn estimate(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        opts: &EstimateOptions,
    ) -> Result<Estimated>;

    /// Whether the method gives advice on where to measure next.
    fn advises(&self) -> bool {
        false
    }

    /// Where to measure next, at the latest estimate.
    fn advise(
        &self,
        spec: &SessionSpec,
        samples: &[Sample],
        request: &AdviceRequest,
    ) -> Result<Advice> {
        let _ = (spec, samples, request);
        Err(Error::invalid(
            "candidates",
            "advice is for sessions of method `internal` or `kinematic`",
        ))
    }
}

/// Builds the registry: the [`Method`] enum (one variant per method), its
/// module, its wire name and the list of every method.
macro_rules! methods {
    ($($variant:ident => $module:path,)*) => {
        /// A calibration method: one of the registered [`MethodModule`]s.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum Method {
            $(
                #[doc = concat!("`", stringify!($module), "`.")]
                $variant,
            )*
        }

        impl Method {
            /// Every method, in the order of the registry.
            pub const ALL: &'static [Method] = &[$(Method::$variant,)*];

            /// The module implementing the method.
            pub fn module(self) -> &'static dyn MethodModule {
                match self {
                    $(Method::$variant => &$module,)*
                }
            }
        }
    };
}

methods! {
    Internal => internal::Internal,
    Camera => camera::Camera,
    Velocity => velocity::Velocity,
    Kinematic => kinematic::Kinematic,
    Tcp => tcp::Tcp,
    CameraCalibration => camera_calibration::CameraCalibration,
}

impl Method {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        self.module().name()
    }

    /// From the wire name.
    pub fn parse(s: &str) -> Option<Self> {
        Method::ALL.iter().copied().find(|m| m.as_str() == s)
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_method_has_a_distinct_wire_name_that_parses_back() {
        for (i, m) in Method::ALL.iter().enumerate() {
            assert_eq!(Method::parse(m.as_str()), Some(*m));
            assert!(!m.module().summary().is_empty());
            for n in &Method::ALL[i + 1..] {
                assert_ne!(m.as_str(), n.as_str());
            }
        }
        assert_eq!(Method::parse("nope"), None);
    }
}
