//! `qvis serve`: the HTTP service.

use std::path::PathBuf;

use anyhow::Result;
use qvis::server::{self, Config};

#[derive(clap::Args)]
pub struct ServeArgs {
    /// A TOML file overriding the embedded defaults (`config/default.toml`);
    /// environment variables QVIS__SECTION__KEY override both.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Print the effective configuration and exit.
    #[arg(long)]
    print_config: bool,
}

pub fn run(args: &ServeArgs) -> Result<()> {
    let config = Config::load(args.config.as_deref(), std::env::vars())?;
    if args.print_config {
        print!("{}", toml::to_string(&config)?);
        return Ok(());
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(server::serve(config))?;
    Ok(())
}
