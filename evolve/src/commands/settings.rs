//! `evolve settings`: a run's settings as TOML (or JSON), for `--settings`
//! and study manifests.

use std::io::Write;

use anyhow::Context;

use crate::cli::PrintSettingsArgs;

pub fn run(args: PrintSettingsArgs) -> anyhow::Result<()> {
    let settings = super::settings(&args.settings)?;
    let text = if args.json {
        settings.to_json_string() + "\n"
    } else {
        settings.to_toml_string()?
    };
    match &args.output {
        Some(path) => std::fs::write(path, text)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => std::io::stdout().lock().write_all(text.as_bytes())?,
    }
    Ok(())
}
