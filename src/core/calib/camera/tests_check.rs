//! The model check on the simulated cell: a lens with k1 = −0.21
//! given to method 2 as a distortion-free model, the same lens behind a
//! 10 mm flat port in water given as the thesis model, and a correctly
//! modelled camera with the declared noise.

use nalgebra::{Vector2, Vector3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::check::pnp_model_check;
use super::scenes::*;
use super::*;
use crate::core::calib::model_check::{Pattern, DEFAULT_SIGNIFICANCE};
use crate::core::pose::Pose;

/// The cell: 24 grid points in a 600 x 600 x 400 mm volume, T_bb1, and a
/// camera 1.1 m away (an 800 px lens on a 1280 x 960 sensor) looking at it
/// obliquely.
struct Cell {
    grid: Vec<Vector3<f64>>,
    current: Vec<Vector3<f64>>,
    truth: Pose,
    from: Vector3<f64>,
}

fn cell() -> Cell {
    let mut rng = ChaCha8Rng::seed_from_u64(34);
    let grid = box_points(
        &mut rng,
        24,
        Vector3::zeros(),
        Vector3::new(300.0, 300.0, 200.0),
    );
    let truth = Pose::from_euler_zyz([50.0, 100.0, 150.0], [-0.7835, 0.1233, 0.7873]).unwrap();
    let current = grid
        .iter()
        .map(|p| truth.inverse().transform_point(p))
        .collect();
    Cell {
        grid,
        current,
        truth,
        from: Vector3::new(300.0, -500.0, 950.0),
    }
}

/// The thesis' model of the same matrix (f = 8 mm, 100 px/mm).
fn thesis_lens() -> ThesisLens {
    ThesisLens {
        focal_length: 8.0,
        scale: [100.0, 100.0],
        principal_point: [640.0, 480.0],
    }
}

struct Outcome {
    position_error: f64,
    std: f64,
    rms: f64,
    check: crate::core::calib::model_check::ModelCheck,
}

/// Method 2 with `model` on exact images by `truth`, noise declared 0.1 px.
fn fit(c: &Cell, truth: &Camera, model: &Camera) -> Outcome {
    fit_noisy(c, truth, model, None)
}

/// [`fit`] with the images perturbed by the declared noise when `rng`.
fn fit_noisy(c: &Cell, truth: &Camera, model: &Camera, rng: Option<&mut ChaCha8Rng>) -> Outcome {
    let mut image: Vec<Vector2<f64>> = c.grid.iter().map(|p| truth.image(p).unwrap()).collect();
    if let Some(rng) = rng {
        for m in &mut image {
            *m += noise(rng, 0.1);
        }
    }
    for m in &image {
        assert!(
            (0.0..1280.0).contains(&m.x) && (0.0..960.0).contains(&m.y),
            "{m}"
        );
    }
    let sigma = 0.1;
    let o = CameraOptions {
        image_sigma: Some(sigma),
        ..CameraOptions::default()
    };
    let e = estimate_pnp(model, &c.current, &image, &o).unwrap();
    let t = e.estimate.base_from_current;
    let check =
        pnp_model_check(model, &c.current, &image, &t, sigma, DEFAULT_SIGNIFICANCE).unwrap();
    let s = e.estimate.quality.std_position;
    Outcome {
        position_error: (t.translation - c.truth.translation).norm(),
        std: (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt(),
        rms: e.estimate.quality.residual_rms,
        check,
    }
}

#[test]
fn unmodelled_distortion_is_caught_and_named_radial() {
    let c = cell();
    let truth = look_at(lens_k(-0.21, 0.0), None, c.from, Vector3::zeros());
    let given = Camera {
        lens: lens_k(0.0, 0.0).into(),
        ..truth
    };
    let o = fit(&c, &truth, &given);
    eprintln!(
        "k1 = −0.21 given as distortion-free: {:.2} mm off, std {:.2} mm, RMS {:.2} px; {}",
        o.position_error, o.std, o.rms, o.check.reason
    );

    assert!(
        !o.check.passed && o.check.p_value < 1e-3,
        "{}",
        o.check.reason
    );
    assert_eq!(o.check.pattern, Pattern::Radial, "{}", o.check.reason);
    assert!(o.check.reason.contains("distortion"));
    // the fit is wrong by many times its own std: what the check is for
    assert!(o.position_error > 3.0 * o.std);
}

#[test]
fn an_unmodelled_port_is_caught_and_named_port() {
    let c = cell();
    // the same lens behind a 10 mm acrylic window 15 mm from the centre,
    // water outside; given to method 2 as the thesis' model
    let truth = look_at(
        lens_k(-0.21, 0.0),
        Some(water_port(15.0, 10.0, 0.0)),
        c.from,
        Vector3::zeros(),
    );
    let given = Camera::with_lens(thesis_lens(), None, truth.base_from_camera).unwrap();
    let o = fit(&c, &truth, &given);
    eprintln!(
        "lens k1 = −0.21 behind a 10 mm port given as the thesis model: {:.1} mm off, std {:.2} mm, RMS {:.2} px; {}",
        o.position_error, o.std, o.rms, o.check.reason
    );

    assert!(
        !o.check.passed && o.check.p_value < 1e-3,
        "{}",
        o.check.reason
    );
    assert_eq!(o.check.pattern, Pattern::Port, "{}", o.check.reason);
    assert!(o.position_error > 3.0 * o.std);
}

#[test]
fn both_causes_are_still_named_with_the_declared_noise_on_the_images() {
    let c = cell();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let lens = look_at(lens_k(-0.21, 0.0), None, c.from, Vector3::zeros());
    let distortion_free = Camera {
        lens: lens_k(0.0, 0.0).into(),
        ..lens
    };
    let ported = look_at(
        lens_k(-0.21, 0.0),
        Some(water_port(15.0, 10.0, 0.0)),
        c.from,
        Vector3::zeros(),
    );
    let thesis = Camera::with_lens(thesis_lens(), None, ported.base_from_camera).unwrap();
    for _ in 0..50 {
        let a = fit_noisy(&c, &lens, &distortion_free, Some(&mut rng));
        assert_eq!(a.check.pattern, Pattern::Radial, "{}", a.check.reason);
        let b = fit_noisy(&c, &ported, &thesis, Some(&mut rng));
        assert_eq!(b.check.pattern, Pattern::Port, "{}", b.check.reason);
    }
}

#[test]
fn the_same_cell_correctly_modelled_passes() {
    let c = cell();
    for cam in [
        look_at(lens_k(-0.21, 0.0), None, c.from, Vector3::zeros()),
        look_at(
            lens_k(-0.21, 0.0),
            Some(water_port(15.0, 10.0, 0.0)),
            c.from,
            Vector3::zeros(),
        ),
    ] {
        let o = fit(&c, &cam, &cam);
        assert!(o.check.passed, "{}", o.check.reason);
        assert!(o.position_error < 1e-6);
    }
}

/// The false-alarm rate of the check on a correctly modelled camera with
/// noise as declared: near the significance level, at three levels, over
/// 1000 draws (binomial bounds at ~4σ).
#[test]
fn false_alarms_are_near_the_significance_level() {
    let c = cell();
    let cam = look_at(
        lens_k(-0.21, 0.0),
        Some(water_port(15.0, 10.0, 0.0)),
        c.from,
        Vector3::zeros(),
    );
    let exact: Vec<Vector2<f64>> = c.grid.iter().map(|p| cam.image(p).unwrap()).collect();
    let sigma = 0.1;
    let mut rng = ChaCha8Rng::seed_from_u64(1000);
    let draws = 1000;
    let levels = [0.001, 0.01, 0.05];
    let mut alarms = [0usize; 3];
    for _ in 0..draws {
        let image: Vec<Vector2<f64>> = exact.iter().map(|m| m + noise(&mut rng, sigma)).collect();
        let o = CameraOptions {
            image_sigma: Some(sigma),
            ..CameraOptions::default()
        };
        let e = estimate_pnp(&cam, &c.current, &image, &o).unwrap();
        let check = pnp_model_check(
            &cam,
            &c.current,
            &image,
            &e.estimate.base_from_current,
            sigma,
            0.001,
        )
        .unwrap();
        for (k, a) in levels.iter().enumerate() {
            if check.p_value < *a {
                alarms[k] += 1;
            }
        }
    }
    eprintln!(
        "false alarms over {draws} draws: {} at 0.001, {} at 0.01, {} at 0.05",
        alarms[0], alarms[1], alarms[2]
    );
    for (k, a) in levels.iter().enumerate() {
        let expected = a * draws as f64;
        let sd = (draws as f64 * a * (1.0 - a)).sqrt();
        assert!(
            (alarms[k] as f64 - expected).abs() <= 4.0 * sd + 1.0,
            "{} alarms at {a}, {expected} expected",
            alarms[k]
        );
    }
}
