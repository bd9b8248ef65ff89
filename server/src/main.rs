use anyhow::{Context, Result};
use clap::{CommandFactory, FromArgMatches};
use server::cli::{long_version, Cli, Command};

fn main() {
    let matches = Cli::command().long_version(long_version()).get_matches();
    let cli = match Cli::from_arg_matches(&matches) {
        Ok(cli) => cli,
        Err(e) => e.exit(),
    };
    init_logging(&cli.log);
    // `serve` and `demo` shut down gracefully on a signal; every other command removes what
    // it was writing.
    if !matches!(cli.command, Command::Serve(_) | Command::Demo(_)) {
        server::interrupt::install();
    }
    let code = match run(cli.command) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("error: {e:#}");
            1
        }
    };
    exit_without_static_destructors(code);
}

/// Every job has finished and closed its files by now, but worker threads (rayon, the
/// compute pool, cache housekeeping) may still hold GDAL/PROJ/libtorch state. A normal
/// exit runs those libraries' C++ static destructors under them, which corrupted the heap
/// on SIGTERM of `dsmtiles serve` (abort in malloc_consolidate). So flush and leave at once.
fn exit_without_static_destructors(code: i32) -> ! {
    use std::io::Write;
    let _ = std::io::stdout().flush();
    let _ = std::io::stderr().flush();
    // SAFETY: _exit only ends the process; nothing runs after it.
    unsafe { libc::_exit(code) }
}

fn init_logging(filter: &str) {
    let filter = tracing_subscriber::EnvFilter::try_new(filter).unwrap_or_else(|_| "info".into());
    tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .init();
}

fn run(command: Command) -> Result<()> {
    match command {
        Command::Camera(args) => server::cmd_camera::run(args)?,
        Command::Openapi { output } => {
            let yaml = server::api::openapi_yaml().context("serialising the OpenAPI document")?;
            match output {
                Some(path) => server::write_atomically(&path, yaml.as_bytes())
                    .with_context(|| format!("writing {}", path.display()))?,
                None => print!("{yaml}"),
            }
        }
        Command::Dsm(args) => server::cmd_dsm::run(*args)?,
        Command::Dtm(args) => server::cmd_dtm::run(args)?,
        Command::Ortho(args) => server::cmd_ortho::run(args)?,
        Command::Compare(args) => server::cmd_compare::run(args)?,
        Command::Sim(args) => server::cmd_sim::run(args)?,
        Command::Train(args) => server::cmd_train::run(args)?,
        Command::Eval(args) => server::cmd_eval::run(args)?,
        Command::Serve(args) => server::cmd_serve::run(args)?,
        Command::Gt(args) => server::cmd_gt::run(*args)?,
        Command::Demo(args) => server::cmd_demo::run(args)?,
    }
    Ok(())
}
