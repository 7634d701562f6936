//! The CI run of the fuzz harness: every target for a few thousand inputs, and every kept
//! regression input (`regressions/<target>/*.bin`) replayed. Fails on any panic, hang or
//! wrong answer, naming the target and the input.
use std::time::Duration;

use dpod_fuzz::{all_targets, quiet_panics, regression_inputs, run_caught, run_target, RunOptions};

#[test]
fn every_target_survives_a_short_run() {
    quiet_panics();
    let targets = all_targets();
    assert!(targets.len() >= 2, "the harness has no targets");
    let opts = RunOptions {
        inputs: 2_000,
        max_time: Duration::from_secs(5),
        input_timeout: Duration::from_secs(30),
        seed: 18,
    };
    // Two targets at a time (CI has two cores).
    let queue = std::sync::Mutex::new(targets.into_iter());
    let failures = std::sync::Mutex::new(Vec::new());
    std::thread::scope(|s| {
        for _ in 0..2 {
            s.spawn(|| loop {
                let Some(t) = queue.lock().unwrap().next() else {
                    break;
                };
                let r = run_target(t, &opts, |_| {});
                eprintln!(
                    "{}: {} inputs ({} accepted, {} refused) in {:.1} s",
                    r.target, r.inputs, r.accepted, r.rejected, r.seconds
                );
                let mut f = failures.lock().unwrap();
                if r.inputs == 0 {
                    f.push(format!("{}: no input ran", r.target));
                }
                if let Some(x) = r.failure {
                    let shown = &x.input[..x.input.len().min(200)];
                    f.push(format!(
                        "{}: {:?}: {} (input {:?})",
                        x.target,
                        x.kind,
                        x.message,
                        String::from_utf8_lossy(shown)
                    ));
                }
            });
        }
    });
    let failures = failures.into_inner().unwrap();
    assert!(
        failures.is_empty(),
        "fuzz failures:\n{}",
        failures.join("\n")
    );
}

#[test]
fn kept_regression_inputs_pass() {
    quiet_panics();
    let mut failures = Vec::new();
    for t in all_targets() {
        for (path, input) in regression_inputs(t.name()) {
            match run_caught(&*t, &input) {
                Ok(Ok(_)) => {}
                Ok(Err(m)) => failures.push(format!("{}: wrong answer: {m}", path.display())),
                Err(m) => failures.push(format!("{}: panic: {m}", path.display())),
            }
        }
    }
    assert!(failures.is_empty(), "regressions:\n{}", failures.join("\n"));
}
