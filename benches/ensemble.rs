//! Criterion benches of the PENN ensemble rollout (single thread).
//!
//! `ensemble/rollout_1024x30_e5`: 1024 samples x 30 steps, 5 members, layers
//! 20-40-80-120-40-6 ReLU, history 4, all members + JRD every step, as 8 chunks of 128
//! samples run one after another on one thread (the controller's rayon chunking, minus
//! the threads). `ensemble/rollout_1024x30_e5_one_chunk` runs the same work as a single
//! chunk of 1024. The achieved network GFLOP/s is printed once per bench.

mod common;

use std::hint::black_box;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use safenav_core::dynamics::ensemble::{EnsembleModel, Propagation};
use safenav_core::dynamics::{Dynamics, RolloutChunk, RolloutStart, ACTION_DIM, STATE_DIM};

const SAMPLES: usize = 1024;
const HORIZON: usize = 30;

fn model() -> EnsembleModel {
    common::kim_penn(0x1234_5678_9abc_def0, Propagation::RandomMemberPerStep)
}

fn run(
    model: &EnsembleModel,
    start: &RolloutStart,
    controls: &[f32],
    states: &mut [f32],
    disagreement: &mut [f32],
    chunk_size: usize,
) {
    for c in 0..SAMPLES / chunk_size {
        let mut chunk = RolloutChunk {
            num_samples: chunk_size,
            horizon_steps: HORIZON,
            first_sample: c * chunk_size,
            iteration: 7,
            seed: 42,
            controls: &controls[c * HORIZON * ACTION_DIM * chunk_size..]
                [..HORIZON * ACTION_DIM * chunk_size],
            states: &mut states[c * (HORIZON + 1) * STATE_DIM * chunk_size..]
                [..(HORIZON + 1) * STATE_DIM * chunk_size],
            disagreement: &mut disagreement[c * HORIZON * chunk_size..][..HORIZON * chunk_size],
        };
        model.rollout(start, 0.05, &mut chunk);
    }
}

fn bench(c: &mut Criterion) {
    common::print_simd_path();
    let model = model();
    let mut rng = 99u64;
    let steer = common::fill(&mut rng, SAMPLES * HORIZON, 0.4);
    let speed: Vec<f32> = common::fill(&mut rng, SAMPLES * HORIZON, 1.0)
        .iter()
        .map(|v| 6.0 + v)
        .collect();
    let start = RolloutStart {
        state: [0.0, 0.0, 0.1, 6.0, 0.1, 0.05],
        past_states: vec![[0.0, 0.0, 0.1, 5.8, 0.1, 0.04]; 3],
        past_actions: vec![[0.05, 6.0]; 3],
    };
    let flops = (model.flops_per_sample() * SAMPLES * HORIZON) as f64;
    let mut group = c.benchmark_group("ensemble");
    group.sample_size(20);
    group.throughput(Throughput::Elements((SAMPLES * HORIZON) as u64));
    for (name, chunk_size) in [
        ("rollout_1024x30_e5", 128),
        ("rollout_1024x30_e5_one_chunk", SAMPLES),
    ] {
        // Controls laid out per chunk: (horizon, 2, chunk) contiguous for each chunk.
        let mut controls = vec![0.0f32; SAMPLES * HORIZON * ACTION_DIM];
        for k in 0..SAMPLES {
            let (c, j) = (k / chunk_size, k % chunk_size);
            for t in 0..HORIZON {
                let base = c * HORIZON * ACTION_DIM * chunk_size + t * ACTION_DIM * chunk_size + j;
                controls[base] = steer[k * HORIZON + t];
                controls[base + chunk_size] = speed[k * HORIZON + t];
            }
        }
        let mut states = vec![0.0f32; SAMPLES * (HORIZON + 1) * STATE_DIM];
        let mut disagreement = vec![0.0f32; SAMPLES * HORIZON];
        let reps = 10;
        let t0 = Instant::now();
        for _ in 0..reps {
            run(
                &model,
                &start,
                &controls,
                &mut states,
                &mut disagreement,
                chunk_size,
            );
        }
        let secs = t0.elapsed().as_secs_f64() / reps as f64;
        println!(
            "ensemble/{name}: {:.2} ms per rollout, {:.1} GFLOP/s (network only, {:.2} GFLOP)",
            secs * 1e3,
            flops / secs / 1e9,
            flops / 1e9
        );
        group.bench_function(name, |b| {
            b.iter(|| {
                run(
                    &model,
                    &start,
                    black_box(&controls),
                    &mut states,
                    &mut disagreement,
                    chunk_size,
                );
                black_box(&states);
            })
        });
    }
    // The controller's serial rollout of its optimal sequence: one sample.
    let one_controls: Vec<f32> = (0..HORIZON).flat_map(|t| [steer[t], speed[t]]).collect();
    let mut one_states = vec![0.0f32; (HORIZON + 1) * STATE_DIM];
    let mut one_disagreement = vec![0.0f32; HORIZON];
    group.throughput(Throughput::Elements(HORIZON as u64));
    group.bench_function("rollout_1x30_e5", |b| {
        b.iter(|| {
            let mut chunk = RolloutChunk {
                num_samples: 1,
                horizon_steps: HORIZON,
                first_sample: 0,
                iteration: 7,
                seed: 42,
                controls: black_box(&one_controls),
                states: &mut one_states,
                disagreement: &mut one_disagreement,
            };
            model.rollout(&start, 0.05, &mut chunk);
            black_box(&one_states);
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
