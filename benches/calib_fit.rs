//! Fit times of the calibration module (targets: ellipsoid of 10 000 points
//! under 10 ms). `cargo bench --bench calib_fit` (add `-- --quick` for a
//! short run).

use std::hint::black_box;

use compassd::calib::{
    fit_circle, fit_ellipsoid, fit_ellipsoid_with, fit_level, fit_sphere, LevelModel,
    OutlierOptions,
};
use criterion::{criterion_group, criterion_main, Criterion};
use rand::{rngs::SmallRng, Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// Points on an ellipsoid: offset (30, -20, 12) uT, mild soft iron, 50 uT,
/// 0.2 uT noise, directions uniform on the sphere.
fn ellipsoid_points(n: usize, soft: bool) -> Vec<[f64; 3]> {
    let mut rng = SmallRng::seed_from_u64(42);
    let noise = Normal::new(0.0, 0.2).unwrap();
    let s = if soft {
        [[1.10, 0.05, -0.03], [0.05, 0.92, 0.04], [-0.03, 0.04, 1.02]]
    } else {
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
    };
    let b = [30.0, -20.0, 12.0];
    (0..n)
        .map(|_| {
            let v = loop {
                let v: [f64; 3] = [
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                ];
                let n2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2];
                if n2 > 0.01 && n2 <= 1.0 {
                    let k = 50.0 / n2.sqrt();
                    break [v[0] * k, v[1] * k, v[2] * k];
                }
            };
            let mut p = [0.0; 3];
            for (i, pi) in p.iter_mut().enumerate() {
                *pi = b[i]
                    + s[i][0] * v[0]
                    + s[i][1] * v[1]
                    + s[i][2] * v[2]
                    + noise.sample(&mut rng);
            }
            p
        })
        .collect()
}

fn benches(c: &mut Criterion) {
    let e10k = ellipsoid_points(10_000, true);
    let s10k = ellipsoid_points(10_000, false);
    // A level turn: 21 uT horizontal field, offset (30, -20), 0.2 uT noise.
    let mut rng = SmallRng::seed_from_u64(7);
    let noise = Normal::new(0.0, 0.2).unwrap();
    let c1k: Vec<[f64; 2]> = (0..1000)
        .map(|i| {
            let a = (i as f64 * 0.36).to_radians();
            [
                30.0 + 21.0 * a.cos() + noise.sample(&mut rng),
                -20.0 - 21.0 * a.sin() + noise.sample(&mut rng),
            ]
        })
        .collect();
    // The same turn heeling 5-10 degrees: body-frame samples with tilt.
    let mut tilts = Vec::new();
    let mut level1k = Vec::new();
    for i in 0..1000 {
        let h = (i as f64 * 0.36).to_radians();
        let (pitch, roll) = (3.0 * (h * 5.0).sin(), 7.0 + 3.0 * (h * 3.0).cos());
        let (sp, cp) = pitch.to_radians().sin_cos();
        let (sr, cr) = roll.to_radians().sin_cos();
        // Level field (21 cos h, -21 sin h, 45) rotated into the body:
        // body = Rx(roll)^T Ry(pitch)^T level.
        let l = [21.0 * h.cos(), -21.0 * h.sin(), 45.0];
        let a = [cp * l[0] - sp * l[2], l[1], sp * l[0] + cp * l[2]];
        let m = [a[0], cr * a[1] + sr * a[2], -sr * a[1] + cr * a[2]];
        level1k.push([
            30.0 + m[0] + noise.sample(&mut rng),
            -20.0 + m[1] + noise.sample(&mut rng),
            12.0 + m[2] + noise.sample(&mut rng),
        ]);
        tilts.push((pitch, roll));
    }

    c.bench_function("ellipsoid_10000_with_outlier_rejection", |b| {
        b.iter(|| fit_ellipsoid(black_box(&e10k)))
    });
    c.bench_function("ellipsoid_10000_no_rejection", |b| {
        b.iter(|| fit_ellipsoid_with(black_box(&e10k), &OutlierOptions::NONE))
    });
    c.bench_function("sphere_10000", |b| b.iter(|| fit_sphere(black_box(&s10k))));
    c.bench_function("circle_1000", |b| b.iter(|| fit_circle(black_box(&c1k))));
    c.bench_function("level_tilt_aware_soft_iron_1000", |b| {
        b.iter(|| fit_level(black_box(&level1k), Some(&tilts), LevelModel::SoftIron))
    });
}

criterion_group!(calib, benches);
criterion_main!(calib);
