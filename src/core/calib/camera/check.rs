//! The model check of camera fits ([`crate::core::calib::model_check`]):
//! the candidate structures an image residual can show, and the check of a
//! (several-camera) PnP estimate.
//!
//! - **radial**: the image-space field of a radial distortion polynomial
//!   about the principal point, `Δ[u, v] = [fx x_n, fy y_n] r^{2j}`,
//!   `j = 1, 2, 3` (`x_n = (u − cx)/fx`, `r² = x_n² + y_n²` of the
//!   predicted pixel): residuals that grow with the image radius, what an
//!   unmodelled (or wrong) lens distortion leaves. Model-independent: the
//!   same field for every lens.
//! - **port**: with a modelled port whose geometry is not fitted,
//!   `∂[u, v]/∂(d, n_x, n_y)` (a mis-placed port, first order; its
//!   thickness and indices are given, and their changes mimic a radial
//!   distortion too closely to be told from one); without one, a refit with a nominal
//!   window into water on the optical axis ([`nominal_ports`]) and the drop
//!   of χ² it gives, a likelihood ratio. (The effect, a magnification by
//!   the water's index growing with the angle to the normal as
//!   `tan θ (1 + tan² θ)` plus a depth-dependent shift, is far beyond the
//!   first order: linearised at `μ_w = 1`, its fitted coefficient at the
//!   wrong model's pose even comes out with the unphysical sign, and a
//!   barrel lens then passes for a window.)
//! - **pose-dependent** (calibration only): a marker offset in the tool
//!   frame, `∂[u, v]/∂m`, when the marker is not refined.
//!
//! Columns of one camera are zero on the rows of the others; several
//! cameras' columns form one candidate per structure.

use nalgebra::{DMatrix, DVector, Vector2, Vector3};

use super::lens::{LensModel, MIN_DEPTH_MM};
use super::model::Camera;
use super::multi::{estimate_pnp_multi, View};
use super::port::{FlatPort, RefractiveIndex};
use super::search::CameraOptions;
use crate::core::calib::model_check::{self, Candidate, Evidence, ModelCheck, Pattern};
use crate::core::error::{Error, Result};
use crate::core::pose::Pose;
use crate::core::rotation;

/// One scalar-residual pair: the camera and the point in camera
/// coordinates (mm) it predicts.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Row {
    pub camera: usize,
    pub pc: Vector3<f64>,
}

/// Which port parameters the fit already estimates (their columns are not
/// a candidate).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct Fitted {
    pub port: bool,
}

/// The radial candidate, and the port candidate of the cameras that have a
/// port (a mis-modelled one), for the rows (two scalar residuals each),
/// whitened by `sigma` (px). (An unmodelled port is judged by a refit,
/// [`nominal_ports`].)
pub(crate) fn camera_candidates(
    cameras: &[Camera],
    rows: &[Row],
    sigma: f64,
    fitted: Fitted,
) -> Result<Vec<Candidate>> {
    let m = 2 * rows.len();
    let nc = cameras.len();
    // radial: 3 columns per camera
    let mut radial = DMatrix::zeros(m, 3 * nc);
    // port: its distance and normal, per camera with a port (the
    // thickness and indices are given, API "port")
    let mut port = DMatrix::zeros(m, 3 * nc);
    for (i, r) in rows.iter().enumerate() {
        let cam = &cameras[r.camera];
        let uv = cam.image_in_camera(&r.pc)?;
        let [fx, fy, cx, cy] = cam.lens.matrix();
        let (xn, yn) = ((uv.x - cx) / fx, (uv.y - cy) / fy);
        let r2 = xn * xn + yn * yn;
        let mut pw = 1.0;
        for j in 0..3 {
            pw *= r2;
            radial[(2 * i, 3 * r.camera + j)] = fx * xn * pw / sigma;
            radial[(2 * i + 1, 3 * r.camera + j)] = fy * yn * pw / sigma;
        }
        if cam.port.is_some() && !fitted.port {
            let (_, _, _, dport, _) = cam.derivatives_in_camera(&r.pc)?;
            for k in 0..3 {
                port[(2 * i, 3 * r.camera + k)] = dport[(0, k)] / sigma;
                port[(2 * i + 1, 3 * r.camera + k)] = dport[(1, k)] / sigma;
            }
        }
    }
    let mut out = vec![Candidate {
        pattern: Pattern::Radial,
        evidence: Evidence::Columns {
            columns: radial,
            nonnegative: false,
        },
        what: "radial terms r³, r⁵, r⁷ about the principal point".into(),
        cause: "The residuals grow with the image radius: unmodelled or wrong lens distortion (give the lens' distortion coefficients, or calibrate them with refine \"distortion\")".into(),
    }];
    if !fitted.port && cameras.iter().any(|c| c.port.is_some()) {
        out.push(Candidate {
            pattern: Pattern::Port,
            evidence: Evidence::Columns {
                columns: port,
                nonnegative: false,
            },
            what: "changes of the flat port's distance and normal".into(),
            cause: "The residuals grow with the angle to the port's normal: the port is mis-modelled (check its distance and normal, or refine \"port\"; and its thickness and indices)".into(),
        });
    }
    Ok(out)
}

/// The water's index of the nominal port of [`nominal_ports`].
pub const NOMINAL_WATER_INDEX: f64 = 1.333;

/// The cameras with a nominal flat port added where they have none: a
/// single interface on the optical axis into water
/// ([`NOMINAL_WATER_INDEX`]) at 1% of the nearest point's depth (at least
/// 1 mm). A refit with them says whether an unmodelled window explains
/// the residuals (the effect, a magnification by a third, is far beyond
/// the first order). `None` when every camera has a port.
pub(crate) fn nominal_ports(cameras: &[Camera], rows: &[Row]) -> Option<Vec<Camera>> {
    if cameras.iter().all(|c| c.port.is_some()) {
        return None;
    }
    let mut near = vec![f64::INFINITY; cameras.len()];
    for r in rows {
        near[r.camera] = near[r.camera].min(r.pc.z);
    }
    Some(
        cameras
            .iter()
            .zip(&near)
            .map(|(c, z)| match c.port {
                Some(_) => *c,
                None => Camera {
                    port: Some(FlatPort {
                        normal: Vector3::z(),
                        distance: (0.01 * z).max(1.0).min(0.5 * z.max(MIN_DEPTH_MM)),
                        thickness: 0.0,
                        refractive_index: RefractiveIndex {
                            inside: 1.0,
                            glass: 1.0,
                            outside: NOMINAL_WATER_INDEX,
                        },
                    }),
                    ..*c
                },
            })
            .collect(),
    )
}

/// The candidate of an unmodelled port from the χ² of a refit with
/// [`nominal_ports`] (`chi2_with_port`, whitened) against the fit's `chi2`.
pub(crate) fn refit_port_candidate(chi2: f64, chi2_with_port: f64) -> Candidate {
    Candidate {
        pattern: Pattern::Port,
        evidence: Evidence::Refit {
            delta_chi2: chi2 - chi2_with_port,
            dof: 1,
        },
        what: format!(
            "refitting behind a flat window into water (index {NOMINAL_WATER_INDEX}) on the optical axis"
        ),
        cause: "The residuals grow with the angle to the optical axis the way refraction at a flat window makes them (a magnification by the water's index and a depth-dependent shift): an unmodelled flat port (give the camera's port)".into(),
    }
}

/// The model check of a PnP estimate of T_bb1 (one camera): χ² of the
/// reprojection residuals whitened by `image_sigma` (px), dof `2n − 6`,
/// and the radial and port candidates ([`model_check::check`]).
pub fn pnp_model_check(
    camera: &Camera,
    points_in_current: &[Vector3<f64>],
    image: &[Vector2<f64>],
    base_from_current: &Pose,
    image_sigma: f64,
    significance: f64,
) -> Result<ModelCheck> {
    if image.len() != points_in_current.len() {
        return Err(Error::invalid("image", "must pair with points_in_current"));
    }
    let views: Vec<View> = points_in_current
        .iter()
        .zip(image)
        .map(|(c, m)| View {
            camera: 0,
            current: *c,
            image: *m,
        })
        .collect();
    multi_pnp_model_check(
        std::slice::from_ref(camera),
        &views,
        base_from_current,
        image_sigma,
        significance,
    )
}

/// [`pnp_model_check`] of a several-camera estimate.
pub fn multi_pnp_model_check(
    cameras: &[Camera],
    views: &[View],
    base_from_current: &Pose,
    image_sigma: f64,
    significance: f64,
) -> Result<ModelCheck> {
    if !(image_sigma.is_finite() && image_sigma > 0.0) {
        return Err(Error::invalid(
            "image_sigma",
            "must be a finite number > 0 px",
        ));
    }
    let n = views.len();
    let mut r = DVector::zeros(2 * n);
    let mut j = DMatrix::zeros(2 * n, 6);
    let mut rows = Vec::with_capacity(n);
    for (i, v) in views.iter().enumerate() {
        let cam = cameras
            .get(v.camera)
            .ok_or_else(|| Error::invalid(format!("views[{i}].camera"), "no such camera"))?;
        let cb = cam.camera_from_base();
        let rc = base_from_current.rotation * v.current;
        let pc = cb.transform_point(&(rc + base_from_current.translation));
        let (uv, jc) = cam
            .jacobian_in_camera(&pc)
            .map_err(|e| e.at_field(format!("views[{i}]")))?;
        let jb = jc * cb.rotation;
        let jr = -(jb * rotation::skew(&rc));
        let res = (uv - v.image) / image_sigma;
        r[2 * i] = res.x;
        r[2 * i + 1] = res.y;
        for k in 0..3 {
            for row in 0..2 {
                j[(2 * i + row, k)] = jb[(row, k)] / image_sigma;
                j[(2 * i + row, 3 + k)] = jr[(row, k)] / image_sigma;
            }
        }
        rows.push(Row {
            camera: v.camera,
            pc,
        });
    }
    let mut candidates = camera_candidates(cameras, &rows, image_sigma, Fitted::default())?;
    if let Some(ported) = nominal_ports(cameras, &rows) {
        let o = CameraOptions {
            image_sigma: Some(image_sigma),
            initial: Some(*base_from_current),
            ..CameraOptions::default()
        };
        // a refit that fails (a point not beyond the nominal window) is no
        // evidence for the port
        if let Ok(e) = estimate_pnp_multi(&ported, views, &o) {
            let res = &e.estimate.quality.residuals;
            let chi2_port = res.iter().map(|x| x * x).sum::<f64>() / (image_sigma * image_sigma);
            candidates.push(refit_port_candidate(r.norm_squared(), chi2_port));
        }
    }
    model_check::check(&r, &j, &candidates, significance)
}
