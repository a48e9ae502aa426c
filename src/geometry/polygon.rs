//! Convex polygons: area, centroid and the exact derivative of the centroid with respect to
//! the offsets of the supporting half-planes.

use nalgebra::Vector2;

/// A convex polygon with counter-clockwise vertices. Edge `k` runs from `vertices[k]` to
/// `vertices[(k + 1) % n]` and lies on the boundary line of the half-plane tagged
/// `edge_tags[k]`.
#[derive(Debug, Clone, PartialEq)]
pub struct ConvexPolygon {
    pub vertices: Vec<Vector2<f64>>,
    pub edge_tags: Vec<usize>,
}

/// Area and first moment of a polygon, computed about a local origin to avoid cancellation.
#[derive(Debug, Clone, Copy)]
struct Moments {
    area: f64,
    centroid: Vector2<f64>,
}

impl ConvexPolygon {
    /// Number of vertices (= number of edges).
    pub fn len(&self) -> usize {
        self.vertices.len()
    }

    /// True when the polygon has no vertices.
    pub fn is_empty(&self) -> bool {
        self.vertices.is_empty()
    }

    fn moments(&self) -> Moments {
        let n = self.vertices.len();
        if n < 3 {
            return Moments {
                area: 0.0,
                centroid: Vector2::zeros(),
            };
        }
        // Shoelace formula about the vertex mean `o`:
        // A = ½ Σ (v_k × v_{k+1}),  A·c = ⅙ Σ (v_k + v_{k+1}) (v_k × v_{k+1}).
        let origin = self.vertices.iter().sum::<Vector2<f64>>() / n as f64;
        let mut twice_area = 0.0;
        let mut moment = Vector2::zeros();
        for k in 0..n {
            let a = self.vertices[k] - origin;
            let b = self.vertices[(k + 1) % n] - origin;
            let cross = a.x * b.y - a.y * b.x;
            twice_area += cross;
            moment += (a + b) * cross;
        }
        let area = 0.5 * twice_area;
        let centroid = if area > 0.0 {
            origin + moment / (3.0 * twice_area)
        } else {
            origin
        };
        Moments { area, centroid }
    }

    /// Area, m² when the coordinates are metres.
    pub fn area(&self) -> f64 {
        self.moments().area
    }

    /// Centroid `c = (1/S) ∫_Ω τ dA` (paper eq. 7).
    pub fn centroid(&self) -> Vector2<f64> {
        self.moments().centroid
    }

    /// Length and midpoint of edge `k`.
    pub fn edge(&self, k: usize) -> (f64, Vector2<f64>) {
        let a = self.vertices[k];
        let b = self.vertices[(k + 1) % self.vertices.len()];
        ((b - a).norm(), (a + b) * 0.5)
    }

    /// Exact derivative of the centroid with respect to the offset `b` of each supporting
    /// half-plane `{t : a·t < b}` with unit `a`, as `(tag, ∂c/∂b)` per edge.
    ///
    /// Moving edge `k` outward by `δb` adds, to first order, a strip of width `δb` along it, so
    /// `∂S/∂b_k = L_k` and `∂(S c)/∂b_k = L_k m_k` (edge length `L_k`, midpoint `m_k`); hence
    /// `∂c/∂b_k = L_k (m_k − c) / S`. Half-planes that support no edge have zero derivative.
    /// This is the matrix `C/S₀` of paper eqs. 18–22, computed from the polygon's edges.
    pub fn centroid_offset_jacobian(&self) -> Vec<(usize, Vector2<f64>)> {
        self.moments_and_offset_jacobian().2.collect()
    }

    /// Area (m²), centroid and the per-edge `(tag, ∂c/∂b)` of
    /// [`Self::centroid_offset_jacobian`], from one computation of the moments. The iterator
    /// is empty when the area is not positive.
    pub fn moments_and_offset_jacobian(
        &self,
    ) -> (
        f64,
        Vector2<f64>,
        impl Iterator<Item = (usize, Vector2<f64>)> + '_,
    ) {
        let Moments { area, centroid } = self.moments();
        let edges = if area > 0.0 { self.vertices.len() } else { 0 };
        let jacobian = (0..edges).map(move |k| {
            let (length, midpoint) = self.edge(k);
            (self.edge_tags[k], (midpoint - centroid) * (length / area))
        });
        (area, centroid, jacobian)
    }
}
