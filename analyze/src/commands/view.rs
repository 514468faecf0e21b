//! `analyze view`: Rerun playback.

use std::time::{Duration, Instant};

use nonaped_analyze::metrics::Selection;
use nonaped_analyze::view::{self, Destination, ViewError};

use super::Outcome;
use crate::cli::ViewArgs;

pub fn run(args: ViewArgs) -> anyhow::Result<Outcome> {
    if !(args.timeout.is_finite() && args.timeout > 0.0) {
        anyhow::bail!("--timeout must be a positive number of seconds");
    }
    let timeout = Duration::from_secs_f64(args.timeout);
    let selection = Selection {
        generations: args.generation,
        evaluations: args.evaluation,
        best: args.best,
    };
    let destination = match (args.save, args.connect) {
        (Some(path), _) => Destination::Save(path),
        (None, Some(url)) => Destination::Connect(url),
        (None, None) => Destination::Spawn,
    };
    let mut last_report = Instant::now();
    let follow = args.follow.then_some(Duration::from_millis(500));
    let beside = args.beside.as_deref();
    let report = view::view(&args.file, &selection, &destination, timeout, follow, beside, |done| {
        if last_report.elapsed() >= Duration::from_secs(2) {
            eprintln!("sent {done} evaluations");
            last_report = Instant::now();
        }
    })
    .map_err(|err| match (&destination, err) {
        (Destination::Spawn, ViewError::Rerun(err)) => anyhow::anyhow!(
            "cannot start the Rerun viewer ({err}); install it with `pip install rerun-sdk==0.36.3`, or write a file with --save out.rrd"
        ),
        (Destination::Connect(url), ViewError::Rerun(err)) => anyhow::anyhow!(
            "cannot stream to {url} ({err}); a viewer's address looks like rerun+http://127.0.0.1:9876/proxy"
        ),
        (_, ViewError::Nothing(path, completion)) => {
            // The damage may be why: warn of it (exit 3).
            Outcome::of(&path, &completion, "showed", 0);
            anyhow::anyhow!("{}: no evaluation to show", path.display())
        }
        (_, err) => err.into(),
    })?;
    let outcome = Outcome::of(&args.file, &report.completion, "showed", report.evaluations);
    if args.follow {
        let len = std::fs::metadata(&args.file).map_or(0, |m| m.len());
        eprintln!(
            "followed {}: read {} bytes of its {len}",
            args.file.display(),
            report.bytes_read
        );
    }
    match &destination {
        Destination::Save(path) => eprintln!(
            "wrote {} ({} evaluations, {} steps); open it with `rerun {}`",
            path.display(),
            report.evaluations,
            report.steps,
            path.display()
        ),
        Destination::Spawn => eprintln!(
            "sent {} evaluations ({} steps) to the viewer",
            report.evaluations, report.steps
        ),
        Destination::Connect(url) => eprintln!(
            "sent {} evaluations ({} steps) to {url}",
            report.evaluations, report.steps
        ),
    }
    Ok(outcome)
}
