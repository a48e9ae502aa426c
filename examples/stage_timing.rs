use std::hint::black_box;
use std::time::Instant;
use cmm_accuracy::geometry::{intersect_half_planes, intersect_half_planes_reference, HalfPlane};
use cmm_accuracy::estimator::estimate_centroid;
#[path = "../benches/support/random_roads.rs"]
mod random_roads;
fn t(f: &dyn Fn()) -> f64 { let mut best = f64::MAX; for _ in 0..7 { let s = Instant::now(); for _ in 0..20 { f() } best = best.min(s.elapsed().as_secs_f64()/20.0) } best }
fn main() {
    for n in [1024usize, 65536] {
        let (_, v) = random_roads::bounded_vehicles(n, 1000 * n as u64);
        let noisy: Vec<HalfPlane> = v.iter().enumerate().map(|(i, v)| HalfPlane{normal: -v.normal, offset: v.half_width - v.offset(), tag: i}).collect();
        let free: Vec<HalfPlane> = v.iter().enumerate().map(|(i, v)| HalfPlane{normal: -v.normal, offset: v.half_width, tag: i}).collect();
        let a = t(&|| { black_box(intersect_half_planes(black_box(&noisy))); });
        let b = t(&|| { black_box(intersect_half_planes(black_box(&free))); });
        let c = t(&|| { black_box(estimate_centroid(black_box(&v))); });
        let d = t(&|| { black_box(intersect_half_planes_reference(black_box(&free))); });
        let mut keys: Vec<f64> = free.iter().map(|h| h.normal.y.atan2(h.normal.x)).collect();
        let e = t(&|| { let mut k = keys.clone(); k.sort_unstable_by(f64::total_cmp); black_box(k); });
        keys.clear();
        println!("N={n}: noisy {:.1} us, free {:.1} us, estimate {:.1} us, reference free {:.1} us, f64 sort {:.1} us", a*1e6, b*1e6, c*1e6, d*1e6, e*1e6);
    }
}
