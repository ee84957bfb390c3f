//! Forward latency of the fast inference path: presets paper (the parity fixture's
//! weights) and compact (random weights), batch 1 and 8, on the fixture's inputs, in the
//! default kernel mode (`GEOREF_CPU`, else the best), and paper batch 1 in every mode.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarMap;
use criterion::{criterion_group, criterion_main, Criterion};
use georef::model::{Config, CpuMode, GeoRef};
use std::path::PathBuf;
use std::time::Duration;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/fixtures/georef_parity")).join(name)
}

/// Focalized inputs for `batch` detections (the fixture's cases repeated), `n` points each.
fn inputs(batch: usize, n: usize) -> (Tensor, Tensor, Tensor) {
    let t = candle_core::safetensors::load(fixture("cases.safetensors"), &Device::Cpu).unwrap();
    let get = |k: &str| t[k].to_dtype(DType::F32).unwrap();
    let cases = get("input.observed").dim(0).unwrap();
    let idx = Tensor::from_vec((0..batch as u32).map(|i| i % cases as u32).collect::<Vec<_>>(), batch, &Device::Cpu).unwrap();
    let pick = |k: &str| get(k).index_select(&idx, 0).unwrap();
    let (o, p) = (pick("input.observed").narrow(1, 0, n).unwrap(), pick("input.prior").narrow(1, 0, n).unwrap());
    let (r, tr, s) = (pick("input.rotation"), pick("input.translation"), pick("input.size"));
    let obs = o.broadcast_sub(&tr.unsqueeze(1).unwrap()).unwrap();
    let prior = p.broadcast_mul(&s.unsqueeze(1).unwrap()).unwrap().matmul(&r.transpose(1, 2).unwrap()).unwrap();
    (obs, prior, s)
}

/// CPU time consumed so far by all threads of this process, from
/// `/proc/self/task/*/schedstat` (nanoseconds on CPU; Linux only).
fn process_cpu_time() -> Duration {
    let mut ns = 0u64;
    if let Ok(tasks) = std::fs::read_dir("/proc/self/task") {
        for t in tasks.flatten() {
            if let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) {
                ns += s.split_whitespace().next().and_then(|v| v.parse().ok()).unwrap_or(0);
            }
        }
    }
    Duration::from_nanos(ns)
}

fn bench(c: &mut Criterion) {
    // The allocator settings of the `georef` binary, so both report the same latency.
    georef::memory::keep_freed_memory();
    let mut paper = GeoRef::load(&Config::paper(), &fixture("weights.safetensors"), &Device::Cpu).unwrap();
    let varmap = VarMap::new();
    let compact = GeoRef::from_varmap(&Config::compact(), &varmap, &Device::Cpu).unwrap();
    let mut group = c.benchmark_group("forward");
    group.sample_size(20);
    for (name, net) in [("paper", &paper), ("compact", &compact)] {
        for batch in [1usize, 8] {
            let (obs, prior, size) = inputs(batch, net.config().num_points());
            group.bench_function(format!("{name}/b{batch}"), |b| {
                b.iter(|| net.forward(&obs, &prior, &size).unwrap())
            });
        }
    }
    group.finish();

    let mut group = c.benchmark_group("forward_kernels");
    group.sample_size(10);
    let default_mode = paper.cpu_mode();
    let (obs, prior, size) = inputs(1, paper.config().num_points());
    for mode in CpuMode::supported() {
        paper.set_cpu_mode(mode).unwrap();
        group.bench_function(format!("paper/{mode}/b1"), |b| b.iter(|| paper.forward(&obs, &prior, &size).unwrap()));
    }
    paper.set_cpu_mode(default_mode).unwrap();
    group.finish();

    // The same forwards measured in CPU time summed over all threads: on a machine whose
    // cores are shared with other work this is the stable figure (an idle 2-core machine
    // runs a forward in at least half of it).
    let mut group = c.benchmark_group("forward_cpu_time");
    group.sample_size(10);
    for (name, net) in [("paper", &paper), ("compact", &compact)] {
        let (obs, prior, size) = inputs(1, net.config().num_points());
        group.bench_function(format!("{name}/b1"), |b| {
            b.iter_custom(|iters| {
                let start = process_cpu_time();
                for _ in 0..iters {
                    net.forward(&obs, &prior, &size).unwrap();
                }
                process_cpu_time() - start
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
