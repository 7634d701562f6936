//! A fuzzing harness on stable Rust (issue 18): every [`Target`] gets random and mutated
//! inputs, run on a worker thread under `catch_unwind` with a wall-clock limit. A panic, a
//! hang (no answer within the limit) or a broken invariant (the target's own check of an
//! accepted answer, e.g. a pose that is not a rotation) is a failure; rejecting an input with
//! an error is a normal outcome. Failing inputs are written to a folder so that they can be
//! kept under `regressions/<target>/` and replayed by the tests.
//!
//! The targets live in [`loaders`] (file formats and readers) and [`solvers`] (PnP, Kabsch,
//! ICP, P3P, EPnP); [`all_targets`] lists them. `cargo xtask fuzz` runs them.
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub mod loaders;
pub mod solvers;

/// What a target made of one input: both are fine.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Verdict {
    /// The input was accepted and the answer passed the target's checks.
    Accepted,
    /// The input was refused with an error.
    Rejected,
}

/// One fuzz target.
pub trait Target: Send + Sync {
    /// Short name (`ply`, `pnp_ransac`, …), used on the command line and for the folders.
    fn name(&self) -> &'static str;
    /// Valid inputs the mutator starts from (may be empty: then inputs are random bytes).
    fn seeds(&self) -> Vec<Vec<u8>> {
        Vec::new()
    }
    /// Runs one input. `Ok` for accepted and rejected inputs alike; `Err(message)` when an
    /// accepted answer breaks an invariant (a silent wrong answer).
    fn run(&self, input: &[u8]) -> Result<Verdict, String>;
}

/// Every target of the harness.
pub fn all_targets() -> Vec<Arc<dyn Target>> {
    let mut t = loaders::targets();
    t.extend(solvers::targets());
    t
}

/// Reads typed values from fuzz bytes (a small stand-in for the `arbitrary` crate): once the
/// bytes run out every read gives zero, so any byte string is a valid case.
pub struct Reader<'a> {
    bytes: &'a [u8],
}

impl<'a> Reader<'a> {
    pub fn new(bytes: &'a [u8]) -> Self {
        Self { bytes }
    }

    /// Bytes not yet read.
    pub fn remaining(&self) -> usize {
        self.bytes.len()
    }

    pub fn u8(&mut self) -> u8 {
        match self.bytes.split_first() {
            Some((&b, rest)) => {
                self.bytes = rest;
                b
            }
            None => 0,
        }
    }

    pub fn u32(&mut self) -> u32 {
        u32::from_le_bytes([self.u8(), self.u8(), self.u8(), self.u8()])
    }

    pub fn u64(&mut self) -> u64 {
        (self.u32() as u64) | ((self.u32() as u64) << 32)
    }

    pub fn bool(&mut self) -> bool {
        self.u8() & 1 == 1
    }

    /// An integer in `lo..=hi`.
    pub fn usize_in(&mut self, lo: usize, hi: usize) -> usize {
        if hi <= lo {
            return lo;
        }
        lo + (self.u32() as usize) % (hi - lo + 1)
    }

    /// A float that is often a hostile value: the tag byte picks NaN, ±inf, ±0, huge, tiny or
    /// subnormal values, raw bit patterns, or (most often) a moderate value in ±`scale`.
    pub fn f64(&mut self, scale: f64) -> f64 {
        match self.u8() {
            0 => f64::NAN,
            1 => f64::INFINITY,
            2 => f64::NEG_INFINITY,
            3 => 0.0,
            4 => -0.0,
            5 => 1e300,
            6 => -1e300,
            7 => 1e-300,
            8 => f64::MIN_POSITIVE / 4.0,
            9 => f64::from_bits(self.u64()),
            10 => f64::MAX,
            11 => (self.u32() as f64) * 1e6,
            _ => {
                let unit = self.u32() as f64 / u32::MAX as f64;
                (2.0 * unit - 1.0) * scale
            }
        }
    }
}

/// Text fragments that often break parsers of numbers and headers.
const INTERESTING: &[&[u8]] = &[
    b"-1",
    b"0",
    b"-0",
    b"nan",
    b"NaN",
    b"inf",
    b"-inf",
    b"1e309",
    b"-1e309",
    b"4294967295",
    b"4294967296",
    b"18446744073709551616",
    b"9999999999999999999999",
    b"2147483648",
    b"1e-320",
    b"\"",
    b"{",
    b"}",
    b"[",
    b"]",
    b",",
    b"\n",
    b"\r\n",
    b" ",
    b"\0",
    b"\xff\xfe",
    b"null",
    b"true",
    b"end_header\n",
    b"element vertex 4294967295\n",
    b"property list uchar int vertex_indices\n",
];

/// Makes the next input: random bytes, or a seed mutated 1–8 times (bit flips, byte
/// overwrites, insertions, deletions, chunk copies, truncation, splices of another seed,
/// interesting fragments).
pub fn next_input(rng: &mut ChaCha8Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    if seeds.is_empty() || rng.random_range(0..16) == 0 {
        let n = match rng.random_range(0..4) {
            0 => rng.random_range(0..16),
            1 => rng.random_range(0..256),
            _ => rng.random_range(0..4096),
        };
        return (0..n).map(|_| rng.random()).collect();
    }
    let mut v = seeds[rng.random_range(0..seeds.len())].clone();
    let rounds = 1 << rng.random_range(0..4);
    for _ in 0..rounds {
        mutate(rng, &mut v, seeds);
    }
    v
}

fn mutate(rng: &mut ChaCha8Rng, v: &mut Vec<u8>, seeds: &[Vec<u8>]) {
    let pos = |rng: &mut ChaCha8Rng, len: usize| rng.random_range(0..=len);
    match rng.random_range(0..9) {
        0 if !v.is_empty() => {
            let i = rng.random_range(0..v.len());
            v[i] ^= 1 << rng.random_range(0..8);
        }
        1 if !v.is_empty() => {
            let i = rng.random_range(0..v.len());
            v[i] = rng.random();
        }
        2 => {
            let i = pos(rng, v.len());
            let n = rng.random_range(1..16);
            let bytes: Vec<u8> = (0..n).map(|_| rng.random()).collect();
            v.splice(i..i, bytes);
        }
        3 if !v.is_empty() => {
            let i = rng.random_range(0..v.len());
            let n = rng.random_range(1..=(v.len() - i).min(64));
            v.drain(i..i + n);
        }
        4 if !v.is_empty() => {
            let i = rng.random_range(0..v.len());
            let n = rng.random_range(1..=(v.len() - i).min(256));
            let chunk = v[i..i + n].to_vec();
            let j = pos(rng, v.len());
            v.splice(j..j, chunk);
        }
        5 => {
            let n = pos(rng, v.len());
            v.truncate(n);
        }
        6 if !seeds.is_empty() => {
            let other = &seeds[rng.random_range(0..seeds.len())];
            let i = pos(rng, v.len());
            let j = pos(rng, other.len());
            v.truncate(i);
            v.extend_from_slice(&other[j..]);
        }
        _ => {
            // Replace a token (a run of non-separator bytes) with an interesting fragment.
            let frag = INTERESTING[rng.random_range(0..INTERESTING.len())];
            if v.is_empty() {
                v.extend_from_slice(frag);
                return;
            }
            let i = rng.random_range(0..v.len());
            let sep = |b: u8| b" \t\r\n,:[]{}\"".contains(&b);
            let mut end = i;
            while end < v.len() && !sep(v[end]) {
                end += 1;
            }
            v.splice(i..end.max(i), frag.iter().copied());
        }
    }
}

/// A failing input and why it failed.
#[derive(Clone, Debug)]
pub struct Failure {
    pub target: String,
    pub kind: FailureKind,
    pub message: String,
    pub input: Vec<u8>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FailureKind {
    Panic,
    Hang,
    WrongAnswer,
}

/// What a run of one target did.
#[derive(Clone, Debug)]
pub struct RunSummary {
    pub target: String,
    pub inputs: u64,
    pub accepted: u64,
    pub rejected: u64,
    pub seconds: f64,
    /// The first failure; the run stops there (a hung worker cannot be taken back).
    pub failure: Option<Failure>,
}

/// Limits of a run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Inputs to try.
    pub inputs: u64,
    /// Stop earlier after this long.
    pub max_time: Duration,
    /// One input taking longer than this is a hang.
    pub input_timeout: Duration,
    pub seed: u64,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            inputs: 10_000,
            max_time: Duration::from_secs(3600),
            input_timeout: Duration::from_secs(10),
            seed: 0,
        }
    }
}

type Outcome = Result<Result<Verdict, String>, String>;

/// Runs one input under `catch_unwind` and turns a panic into `Err(panic message)`.
pub fn run_caught(target: &dyn Target, input: &[u8]) -> Outcome {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| target.run(input))).map_err(|p| {
        p.downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "panic with a non-string payload".into())
    })
}

/// Silences panic messages on the fuzz worker threads (named `fuzz-…`; the harness reports
/// their panics itself) for the rest of the process; panics elsewhere print as before.
pub fn quiet_panics() {
    let previous = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let worker = std::thread::current()
            .name()
            .is_some_and(|n| n.starts_with("fuzz-"));
        if !worker {
            previous(info)
        }
    }));
}

/// Fuzzes `target` on a worker thread, calling `progress(inputs_done)` now and then.
pub fn run_target(
    target: Arc<dyn Target>,
    opts: &RunOptions,
    mut progress: impl FnMut(u64),
) -> RunSummary {
    let seeds = target.seeds();
    let (to_worker, inputs) = mpsc::sync_channel::<Vec<u8>>(1);
    let (to_driver, outcomes) = mpsc::channel::<Outcome>();
    let t = target.clone();
    std::thread::Builder::new()
        .name(format!("fuzz-{}", target.name()))
        .spawn(move || {
            for input in inputs {
                if to_driver.send(run_caught(&*t, &input)).is_err() {
                    break;
                }
            }
        })
        .expect("spawning the fuzz worker");
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let start = Instant::now();
    let mut s = RunSummary {
        target: target.name().into(),
        inputs: 0,
        accepted: 0,
        rejected: 0,
        seconds: 0.0,
        failure: None,
    };
    while s.inputs < opts.inputs && start.elapsed() < opts.max_time {
        let input = next_input(&mut rng, &seeds);
        if to_worker.send(input.clone()).is_err() {
            break;
        }
        s.inputs += 1;
        let fail = |kind, message| Failure {
            target: target.name().into(),
            kind,
            message,
            input: input.clone(),
        };
        match outcomes.recv_timeout(opts.input_timeout) {
            Ok(Ok(Ok(Verdict::Accepted))) => s.accepted += 1,
            Ok(Ok(Ok(Verdict::Rejected))) => s.rejected += 1,
            Ok(Ok(Err(m))) => s.failure = Some(fail(FailureKind::WrongAnswer, m)),
            Ok(Err(m)) => s.failure = Some(fail(FailureKind::Panic, m)),
            Err(_) => {
                s.failure = Some(fail(
                    FailureKind::Hang,
                    format!("no answer within {:?}", opts.input_timeout),
                ))
            }
        }
        if s.failure.is_some() {
            break;
        }
        if s.inputs.is_multiple_of(1000) {
            progress(s.inputs);
        }
    }
    s.seconds = start.elapsed().as_secs_f64();
    s
}

/// Writes a failing input to `dir/<target>/<kind>-<hash>.bin` and returns the path.
pub fn save_failure(dir: &Path, f: &Failure) -> std::io::Result<PathBuf> {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    f.input.hash(&mut h);
    let d = dir.join(&f.target);
    std::fs::create_dir_all(&d)?;
    let p = d.join(format!("{:?}-{:016x}.bin", f.kind, h.finish()).to_lowercase());
    std::fs::write(&p, &f.input)?;
    Ok(p)
}

/// The kept regression inputs of `target` (`regressions/<target>/*.bin` of this crate).
pub fn regression_inputs(target: &str) -> Vec<(PathBuf, Vec<u8>)> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("regressions")
        .join(target);
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(&dir) {
        let mut paths: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for p in paths {
            if p.extension().is_some_and(|e| e == "bin") {
                if let Ok(b) = std::fs::read(&p) {
                    out.push((p, b));
                }
            }
        }
    }
    out
}

/// A random case generator for targets whose input is structured: fills `n` bytes.
pub fn random_bytes(rng: &mut ChaCha8Rng, n: usize) -> Vec<u8> {
    (0..n).map(|_| rng.random()).collect()
}
