//! Method 2, a fixed external camera (SPEC §5, thesis §3.3–3.4).
//!
//! # Camera model (3.13–3.19)
//!
//! A pinhole camera fixed in the workspace, with its pose in E_b given as
//! `base_from_camera = (R_bc, P_bc)` (so `R_cb = R_bcᵀ`):
//!
//! ```text
//! p_c = R_cb (p_b − P_bc)                                   (3.13–3.14, 3.17–3.18)
//! [u, v] = f / z_c · diag(α1, α2) · [x_c, y_c] + [u0, v0]   (3.15–3.19)
//! ```
//!
//! with `f` in mm, `α1, α2` in pixel/mm and the principal point `[u0, v0]` in
//! pixels (the thesis has none; it is 0 there). Points with `z_c` at or below
//! [`MIN_DEPTH_MM`] are behind the camera or on its plane and have no image:
//! asking for one is a typed error, never a number. The thesis' (3.16)
//! prints `f / (f + z)`; with (3.21) `z_c = f + z_n` that is the same model.
//!
//! # Estimators of T_bb1 = `base_from_current`
//!
//! - [`estimate_pnp`], what a real camera allows: the camera (intrinsics and
//!   pose in E_b) is known, the grid points `c_i` are known in E_b1 (forward
//!   kinematics of the displaced robot), their images `m_i` are measured.
//!   Minimise the reprojection error (pixels)
//!
//!   ```text
//!   F(T) = Σ ‖project(camera, P_bb1 + R_bb1 c_i) − m_i‖²
//!   ```
//!
//!   a perspective-n-point problem for `camera_from_current =
//!   camera_from_base · T_bb1`. Global starts needing no guess: EPnP
//!   (Lepetit, Moreno-Noguer & Fua, 2009: four virtual control points, the
//!   null vector of a 2n × 12 system found by inverse iteration, its scale
//!   from the control-point distances) for point sets with depth, P3P for
//!   fewer than six points, and for (nearly) coplanar ones a plane-to-image
//!   homography; a DLT, and P3P or the homography where they were not tried,
//!   are fallbacks when no start puts every point in front of the camera or
//!   the best fit is poor (RMS > 2 px, or twice the RMS the given σ
//!   implies). The best start is refined by Gauss–Newton with the Armijo
//!   rule, Levenberg–Marquardt where that does not converge
//!   ([`crate::core::lsq::gauss_newton`], [`crate::core::lsq::levenberg_marquardt`]), over a left
//!   rotation-vector perturbation `T ⊞ δ = (exp([δ_r]×) R, t + δ_p)` (taken
//!   in the camera frame, where the projection Jacobian is sparse); a further
//!   start only when it already fits better than the best refined one. The
//!   mirror of the best solution (depth reversal: the second minimum of
//!   planar targets, nearly one for any set seen from afar) is always
//!   refined too, and the lowest cost wins; a distinct second minimum is
//!   reported as the `alternative`.
//!
//!   Checked against wrong minima with `estimate cost > cost at the truth`
//!   over 5000 noisy trials per setting (random, thin and planar sets of 5
//!   to 50 points, cameras 0.6 to 40 set sizes away, 0.5 to 3 px noise, and
//!   the thesis grid): none.
//! - [`estimate_lifted`], the thesis' own variant (3.27–3.30): with each
//!   point's depth `z_c` known (a simulation convenience), lift the image
//!   points back to E_b and run method 1 ([`crate::core::calib::points::estimate`]).
//!
//! Units: mm and rad; image coordinates and reprojection residuals in pixels.
//!
//! # Layout
//!
//! - [`model`]: the camera, projection, its Jacobian and the lift (3.13–3.30);
//! - [`starts`]: the closed-form starts (EPnP, DLT, P3P, homography, mirror)
//!   and the Hartley normalisation;
//! - [`refine`]: the reprojection problem, its normal equations and the
//!   Gauss–Newton / Levenberg–Marquardt refinement of one start;
//! - [`search`]: the start strategy, the best pick, [`estimate_pnp`] and
//!   [`estimate_lifted`].

pub mod calibrate;
pub mod check;
pub mod fisheye;
pub mod lens;
pub(crate) mod lm;
pub mod model;
pub mod multi;
pub mod pinhole;
pub mod port;
pub mod refine;
#[cfg(test)]
mod scenes;
pub mod search;
pub mod starts;
#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_accuracy;
#[cfg(test)]
mod tests_calibrate;
#[cfg(test)]
mod tests_check;
#[cfg(test)]
mod tests_models;
#[cfg(test)]
mod tests_pnp;
pub mod thesis;

pub use calibrate::{
    calibrate_cameras, CalibrationCamera, CalibrationOptions, CalibrationSample, CameraCalibration,
    LeaveOneOut, Naming, Refine,
};
pub use check::{multi_pnp_model_check, pnp_model_check};
pub use lens::{
    FisheyeLens, Lens, LensModel, ParameterJacobian, PinholeLens, ThesisLens, MAX_LENS_PARAMETERS,
    MIN_DEPTH_MM,
};
pub use model::{Camera, CameraDerivatives};
pub use multi::{estimate_pnp_multi, MultiCameraEstimate, View};
pub use port::{FlatPort, Ray, RefractiveIndex};
pub use search::{
    estimate_lifted, estimate_pnp, Alternative, CameraEstimate, CameraOptions,
    AMBIGUITY_COST_RATIO, COPLANAR_RATIO, DEFAULT_TOLERANCE,
};
// The closed-form starts on points and normalised image points, for
// minimal-set estimators (`core::calib::robust`).
#[allow(unused_imports)]
pub(crate) use starts::{dlt, epnp, p3p, p3p_triple};
