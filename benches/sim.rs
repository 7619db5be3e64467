//! Simulator benchmarks: one physics step of the car on the Q2 course (reported
//! as a real-time factor); one 128 x 1024 LiDAR sweep with the column-coherent caster
//! (rays/s) on the rayon pool, on one thread, and from a rolled and pitched sensor;
//! the same sweep with one independent block-max cast per ray, with parry's
//! heightfield cast, and with a plain-Rust bilinear ray marcher as the baseline, all
//! measured in the same run. Ratios, not absolute times, are the point.

use std::hint::black_box;
use std::sync::Arc;
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rayon::prelude::*;

use safenav_sim::collider::TerrainShape;
use safenav_sim::lidar::{march_ray, Lidar, LidarConfig};
use safenav_sim::raycast::TerrainRayCaster;
use safenav_sim::scenario;
use safenav_sim::terrain::Terrain;
use safenav_sim::world::{SimConfig, SimWorld};

use rapier3d::math::{Pose, Vector};

const STEPS_PER_EPISODE: u64 = 2000;

fn q2() -> (scenario::Scenario, Arc<Terrain>) {
    let s = scenario::q2();
    let terrain = Arc::new(Terrain::generate(&s.terrain, 1).expect("q2 terrain"));
    (s, terrain)
}

fn new_world(s: &scenario::Scenario, terrain: &Arc<Terrain>) -> SimWorld {
    let mut w = SimWorld::new(
        terrain.clone(),
        Some(s.course.clone()),
        s.start,
        SimConfig::default(),
        1,
    )
    .expect("world");
    for _ in 0..200 {
        w.step([0.0, 8.33]).expect("warm-up step");
    }
    w
}

/// Physics steps per second, driving at 30 km/h, the world rebuilt (untimed) every
/// `STEPS_PER_EPISODE` steps so the car stays on the course.
fn time_steps(s: &scenario::Scenario, terrain: &Arc<Terrain>, iters: u64) -> Duration {
    let mut total = Duration::ZERO;
    let mut done = 0;
    while done < iters {
        let mut w = new_world(s, terrain);
        let n = (iters - done).min(STEPS_PER_EPISODE);
        let t0 = Instant::now();
        for k in 0..n {
            let steer = 0.1 * (k as f32 * 0.005).sin();
            black_box(w.step([steer, 8.33]).expect("step"));
        }
        total += t0.elapsed();
        done += n;
    }
    total
}

fn sensor_pose() -> Pose {
    Pose::from_parts(
        Vector::new(50.0, 0.0, 1.9),
        rapier3d::math::Rotation::from_rotation_z(0.3),
    )
}

/// A sensor rolled 3 degrees and pitched 4 degrees, as on rough ground.
fn tilted_pose() -> Pose {
    let level = sensor_pose();
    Pose::from_parts(
        level.translation,
        level.rotation
            * rapier3d::math::Rotation::from_rotation_y(4f32.to_radians())
            * rapier3d::math::Rotation::from_rotation_x(3f32.to_radians()),
    )
}

/// CPU time this thread has run, from the kernel's schedstat (ns; Linux only, None
/// elsewhere). On this shared machine wall time includes waiting for a core; CPU time
/// of a one-thread sweep is the closer estimate of an unloaded sweep.
fn thread_cpu_secs() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

/// Mean CPU seconds per call of `f` on the one-thread pool.
fn cpu_secs_per(pool: &rayon::ThreadPool, reps: u64, f: &(dyn Fn(u64) + Sync)) -> f64 {
    pool.install(|| {
        let t0 = thread_cpu_secs();
        for k in 0..reps {
            f(k);
        }
        match (t0, thread_cpu_secs()) {
            (Some(a), Some(b)) => (b - a) / reps as f64,
            _ => f64::NAN,
        }
    })
}

fn march_sweep(lidar: &Lidar, terrain: &Terrain, max_h: f32, pose: Pose) -> usize {
    let cfg = *lidar.config();
    let origin = pose.translation;
    (0..cfg.columns)
        .into_par_iter()
        .map(|col| {
            let (sa, ca) = cfg.azimuth_rad(col).sin_cos();
            (0..cfg.channels)
                .filter(|&ch| {
                    let (se, ce) = cfg.elevation_rad(ch).sin_cos();
                    let d = pose.rotation * Vector::new(ce * ca, ce * sa, se);
                    march_ray(
                        terrain,
                        max_h,
                        origin.to_array(),
                        d.to_array(),
                        cfg.max_range_m,
                        0.5 * terrain.resolution_m(),
                    )
                    .is_some()
                })
                .count()
        })
        .sum()
}

fn benches(c: &mut Criterion) {
    let (s, terrain) = q2();
    let dt = SimConfig::default().dt_secs();
    let shape = TerrainShape::from_terrain(&terrain);
    let caster = TerrainRayCaster::new(terrain.clone());
    let lidar = Lidar::new(LidarConfig::default(), 1).expect("lidar");
    let max_h = terrain.heights_m().iter().cloned().fold(f32::MIN, f32::max);
    let pose = sensor_pose();
    let tilted = tilted_pose();
    let one_thread = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("one-thread pool");

    let mut group = c.benchmark_group("sim");
    group.throughput(Throughput::Elements(1));
    group.bench_function("step", |b| {
        b.iter_custom(|iters| time_steps(&s, &terrain, iters))
    });
    group.throughput(Throughput::Elements(lidar.num_rays() as u64));
    group.sample_size(20);
    group.bench_function("lidar_128x1024", |b| {
        b.iter(|| black_box(lidar.sweep(&caster, pose, 0)))
    });
    group.bench_function("lidar_128x1024_1thread", |b| {
        b.iter(|| one_thread.install(|| black_box(lidar.sweep(&caster, pose, 0))))
    });
    group.bench_function("lidar_128x1024_tilted", |b| {
        b.iter(|| black_box(lidar.sweep(&caster, tilted, 0)))
    });
    group.bench_function("lidar_128x1024_per_ray", |b| {
        b.iter(|| black_box(lidar.sweep_per_ray(&caster, pose, 0)))
    });
    group.sample_size(10);
    group.bench_function("lidar_128x1024_parry", |b| {
        b.iter(|| black_box(lidar.sweep_parry(&terrain, &shape, pose, 0)))
    });
    group.bench_function("lidar_128x1024_march_baseline", |b| {
        b.iter(|| black_box(march_sweep(&lidar, &terrain, max_h, pose)))
    });
    group.finish();

    // One summary with ratios measured here, for the notes.
    let steps = 4000;
    let step_secs = time_steps(&s, &terrain, steps).as_secs_f64() / steps as f64;
    let reps = 10;
    let t0 = Instant::now();
    let mut hits = 0;
    for k in 0..reps {
        hits = lidar.sweep(&caster, pose, k).points_in_sensor.len();
    }
    let sweep_secs = t0.elapsed().as_secs_f64() / reps as f64;
    let time_reps = |f: &dyn Fn(u64) -> usize| {
        let t0 = Instant::now();
        let mut n = 0;
        for k in 0..reps {
            n = f(k);
        }
        (t0.elapsed().as_secs_f64() / reps as f64, n)
    };
    let (one_secs, _) =
        time_reps(&|k| one_thread.install(|| lidar.sweep(&caster, pose, k).points_in_sensor.len()));
    let cpu_sweep = cpu_secs_per(&one_thread, reps, &|k| {
        black_box(lidar.sweep(&caster, pose, k));
    });
    let cpu_tilted = cpu_secs_per(&one_thread, reps, &|k| {
        black_box(lidar.sweep(&caster, tilted, k));
    });
    let cpu_per_ray = cpu_secs_per(&one_thread, reps, &|k| {
        black_box(lidar.sweep_per_ray(&caster, pose, k));
    });
    let (tilted_secs, tilted_hits) =
        time_reps(&|k| lidar.sweep(&caster, tilted, k).points_in_sensor.len());
    let (per_ray_secs, per_ray_hits) =
        time_reps(&|k| lidar.sweep_per_ray(&caster, pose, k).points_in_sensor.len());
    let t0 = Instant::now();
    let parry_hits = lidar
        .sweep_parry(&terrain, &shape, pose, 0)
        .points_in_sensor
        .len();
    let parry_secs = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    let mut march_hits = 0;
    for _ in 0..reps {
        march_hits = march_sweep(&lidar, &terrain, max_h, pose);
    }
    let march_secs = t0.elapsed().as_secs_f64() / reps as f64;
    let rays = lidar.num_rays() as f64;
    let env_secs_per_sim_sec = step_secs / dt as f64 + 10.0 * sweep_secs;
    println!(
        "summary: step {:.1} us -> physics real-time factor {:.0}x ({} Hz); \
         sweep {:.2} ms = {:.2} Mrays/s ({} returns); one thread {:.2} ms = {:.2} Mrays/s; \
         one-thread CPU time: sweep {:.2} ms, tilted {:.2} ms, per-ray {:.2} ms ({:.1}x); \
         tilted {:.2} ms ({} returns); per-ray {:.2} ms ({} returns, {:.1}x slower); parry {:.1} ms ({} returns, {:.1}x slower); \
         march {:.2} ms = {:.2} Mrays/s ({} returns, {:.1}x slower); physics + 10 Hz LiDAR real-time factor {:.1}x; \
         rayon threads {}",
        step_secs * 1e6,
        dt as f64 / step_secs,
        (1.0 / dt).round(),
        sweep_secs * 1e3,
        rays / sweep_secs / 1e6,
        hits,
        one_secs * 1e3,
        rays / one_secs / 1e6,
        cpu_sweep * 1e3,
        cpu_tilted * 1e3,
        cpu_per_ray * 1e3,
        cpu_per_ray / cpu_sweep,
        tilted_secs * 1e3,
        tilted_hits,
        per_ray_secs * 1e3,
        per_ray_hits,
        per_ray_secs / sweep_secs,
        parry_secs * 1e3,
        parry_hits,
        parry_secs / sweep_secs,
        march_secs * 1e3,
        rays / march_secs / 1e6,
        march_hits,
        march_secs / sweep_secs,
        1.0 / env_secs_per_sim_sec,
        rayon::current_num_threads(),
    );
}

criterion_group!(sim, benches);
criterion_main!(sim);
