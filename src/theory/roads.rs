//! Road-angle models: how the N lane normals of one draw are generated.

use std::f64::consts::PI;

use nalgebra::Vector2;
use rand::Rng;

use super::exact::{orthogonal_counts, von_mises_functionals, DensityFunctionals};
use super::TheoryError;

/// Largest accepted von Mises concentration κ (beyond it I₀ overflows nothing but the
/// polygon is unbounded in essentially every draw).
pub const MAX_KAPPA: f64 = 100.0;

/// The distribution of the lane normals of one draw. Angles are radians clockwise from north;
/// the unit normal of angle `a` is `(sin a, cos a)` (east, north).
#[derive(Debug, Clone, PartialEq)]
pub enum RoadModel {
    /// N split as equally as possible over the normals east, north, west, south (paper §3.1).
    Orthogonal,
    /// N iid uniform normal angles on [0, 2π) (paper §3.2).
    Uniform,
    /// N iid von Mises normal angles, density `exp(κ cos(a − mean))/(2π I₀(κ))` (κ = 0 is
    /// uniform).
    VonMises { mean_rad: f64, kappa: f64 },
    /// Fixed normals; only the noise is random.
    Angles { normals_rad: Vec<f64> },
}

/// Unit normal of an angle clockwise from north.
pub fn normal_of(angle_rad: f64) -> Vector2<f64> {
    Vector2::new(angle_rad.sin(), angle_rad.cos())
}

impl RoadModel {
    /// Checks parameters: finite mean, `0 ≤ κ ≤` [`MAX_KAPPA`], finite angles.
    pub fn validate(&self) -> Result<(), TheoryError> {
        match self {
            RoadModel::VonMises { mean_rad, kappa } => {
                if !mean_rad.is_finite() {
                    return Err(TheoryError::InvalidRoads("mean_deg must be finite".into()));
                }
                if !(kappa.is_finite() && (0.0..=MAX_KAPPA).contains(kappa)) {
                    return Err(TheoryError::InvalidRoads(format!(
                        "kappa must be in [0, {MAX_KAPPA}], got {kappa}"
                    )));
                }
                Ok(())
            }
            RoadModel::Angles { normals_rad } => {
                if normals_rad.is_empty() {
                    return Err(TheoryError::InvalidRoads("normals_deg is empty".into()));
                }
                if let Some(i) = normals_rad.iter().position(|a| !a.is_finite()) {
                    return Err(TheoryError::InvalidRoads(format!(
                        "normals_deg[{i}] is not a finite number"
                    )));
                }
                Ok(())
            }
            RoadModel::Orthogonal | RoadModel::Uniform => Ok(()),
        }
    }

    /// True when the normals are random (orthogonal and explicit angles are fixed).
    pub fn is_random(&self) -> bool {
        matches!(self, RoadModel::Uniform | RoadModel::VonMises { .. })
    }

    /// Density functionals of the normal-angle law (uniform is von Mises with κ = 0); `None`
    /// for the discrete models.
    pub fn functionals(&self) -> Option<DensityFunctionals> {
        match self {
            RoadModel::Uniform => Some(von_mises_functionals(0.0)),
            RoadModel::VonMises { kappa, .. } => Some(von_mises_functionals(*kappa)),
            _ => None,
        }
    }

    /// Draws the `n` normals of one sample.
    pub fn draw_normals(&self, n: usize, rng: &mut impl Rng) -> Vec<Vector2<f64>> {
        match self {
            RoadModel::Orthogonal => {
                let counts = orthogonal_counts(n);
                let directions = [
                    Vector2::new(1.0, 0.0),
                    Vector2::new(0.0, 1.0),
                    Vector2::new(-1.0, 0.0),
                    Vector2::new(0.0, -1.0),
                ];
                counts
                    .iter()
                    .zip(directions)
                    .flat_map(|(&c, d)| std::iter::repeat_n(d, c))
                    .collect()
            }
            RoadModel::Uniform => (0..n)
                .map(|_| normal_of(rng.random::<f64>() * 2.0 * PI))
                .collect(),
            RoadModel::VonMises { mean_rad, kappa } => (0..n)
                .map(|_| normal_of(sample_von_mises(*mean_rad, *kappa, rng)))
                .collect(),
            RoadModel::Angles { normals_rad } => {
                normals_rad.iter().map(|&a| normal_of(a)).collect()
            }
        }
    }
}

/// One von Mises angle (radians) by the rejection method of Best and Fisher (1979).
pub fn sample_von_mises(mean: f64, kappa: f64, rng: &mut impl Rng) -> f64 {
    if kappa < 1e-9 {
        return rng.random::<f64>() * 2.0 * PI;
    }
    let tau = 1.0 + (1.0 + 4.0 * kappa * kappa).sqrt();
    let rho = (tau - (2.0 * tau).sqrt()) / (2.0 * kappa);
    let r = (1.0 + rho * rho) / (2.0 * rho);
    loop {
        let u1: f64 = rng.random();
        let u2: f64 = rng.random();
        let u3: f64 = rng.random();
        let z = (PI * u1).cos();
        let f = (1.0 + r * z) / (r + z);
        let c = kappa * (r - f);
        if c * (2.0 - c) - u2 > 0.0 || (c / u2).ln() + 1.0 - c >= 0.0 {
            let angle = f.clamp(-1.0, 1.0).acos();
            return if u3 > 0.5 { mean + angle } else { mean - angle };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::theory::exact::bessel_i;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn von_mises_mean_resultant_length_is_i1_over_i0() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let kappa = 2.0;
        let n = 200_000;
        let (mut c, mut s) = (0.0, 0.0);
        for _ in 0..n {
            let a = sample_von_mises(0.4, kappa, &mut rng);
            c += (a - 0.4).cos();
            s += (a - 0.4).sin();
        }
        let expected = bessel_i(1, kappa) / bessel_i(0, kappa);
        // Standard error of the mean of cos is < 1/√n ≈ 0.0022.
        assert!((c / n as f64 - expected).abs() < 0.01, "{}", c / n as f64);
        assert!((s / n as f64).abs() < 0.01);
    }

    #[test]
    fn orthogonal_split_is_balanced() {
        let normals = RoadModel::Orthogonal.draw_normals(10, &mut ChaCha8Rng::seed_from_u64(0));
        assert_eq!(normals.len(), 10);
        let east = normals.iter().filter(|n| n.x > 0.5).count();
        let south = normals.iter().filter(|n| n.y < -0.5).count();
        assert_eq!((east, south), (3, 2));
    }
}
