//! `gas-etl`: one subcommand per stage of Graph-Assisted Stitching, plus whole pipelines, reports and SQL.
//! This file only parses the command line and dispatches; each verb's flags and handler live in `cli/`.

mod cli;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use cli::{env, runs, sweep, tables, train};

#[derive(Parser)]
#[command(
    name = "gas-etl",
    version,
    about = "Graph-Assisted Stitching (GAS) as columnar pipelines"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    Run(runs::Run),
    Sweep(sweep::Sweep),
    Defaults(tables::Defaults),
    Ingest(tables::Ingest),
    TeFilter(tables::TeFilter),
    Cluster(tables::Cluster),
    Graph(tables::Graph),
    Paths(tables::Paths),
    TrainTdr(train::TrainTdr),
    Embed(train::Embed),
    TrainPolicy(train::TrainPolicy),
    Eval(env::Eval),
    Plan(env::Plan),
    Reach(env::Reach),
    PlanStats(env::PlanStats),
    SubgoalEval(env::SubgoalEval),
    TdrEval(train::TdrEval),
    SynthEmbed(tables::SynthEmbed),
    Inspect(tables::Inspect),
    Validate(tables::Validate),
    Report(runs::Report),
    Query(runs::Query),
    Results(runs::Results),
}

impl Cmd {
    fn exec(self) -> anyhow::Result<()> {
        match self {
            Cmd::Run(a) => a.exec(),
            Cmd::Sweep(a) => a.exec(),
            Cmd::Defaults(a) => a.exec(),
            Cmd::Ingest(a) => a.exec(),
            Cmd::TeFilter(a) => a.exec(),
            Cmd::Cluster(a) => a.exec(),
            Cmd::Graph(a) => a.exec(),
            Cmd::Paths(a) => a.exec(),
            Cmd::TrainTdr(a) => a.exec(),
            Cmd::Embed(a) => a.exec(),
            Cmd::TrainPolicy(a) => a.exec(),
            Cmd::Eval(a) => a.exec(),
            Cmd::Plan(a) => a.exec(),
            Cmd::Reach(a) => a.exec(),
            Cmd::PlanStats(a) => a.exec(),
            Cmd::SubgoalEval(a) => a.exec(),
            Cmd::TdrEval(a) => a.exec(),
            Cmd::SynthEmbed(a) => a.exec(),
            Cmd::Inspect(a) => a.exec(),
            Cmd::Validate(a) => a.exec(),
            Cmd::Report(a) => a.exec(),
            Cmd::Query(a) => a.exec(),
            Cmd::Results(a) => a.exec(),
        }
    }
}

fn main() -> ExitCode {
    // SIGPIPE stays ignored (Rust's default), so that writing to an environment bridge that died is an error
    // the evaluation reports, not a silent death. A closed standard output (`gas-etl inspect T | head`) ends
    // the command quietly, as command-line tools do, with the status a SIGPIPE death gives (128 + 13).
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let msg = info
            .payload()
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| info.payload().downcast_ref::<&str>().copied())
            .unwrap_or("");
        if msg.starts_with("failed printing to stdout") && msg.contains("Broken pipe") {
            std::process::exit(141);
        }
        default_hook(info)
    }));
    if let Err(e) = gas_etl::interrupt::install() {
        eprintln!("warning: SIGINT and SIGTERM will end gas-etl without a checkpoint ({e})");
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    match cli::parse::<Cli>().cmd.exec() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            // thiserror messages already embed their sources; print the outermost one on one line.
            eprintln!("error: {}", e.to_string().replace('\n', " "));
            // stopped by a signal: the status a death by it gives (128 + its number), as shells and Slurm expect
            match gas_etl::interrupt::requested() {
                Some(sig) => ExitCode::from((128 + sig) as u8),
                None => ExitCode::from(2),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// Every subcommand says what it does and every flag and argument what it means (settings' flags read
    /// their text from the setting's field, see `gas_etl::params::doc`); building the help also checks that
    /// every such field exists.
    #[test]
    fn every_verb_flag_and_argument_has_a_description() {
        let mut missing = Vec::new();
        let mut stack = vec![(String::from("gas-etl"), Cli::command())];
        while let Some((path, cmd)) = stack.pop() {
            if path != "gas-etl" && cmd.get_about().is_none() {
                missing.push(path.clone());
            }
            for arg in cmd.get_arguments() {
                let id = arg.get_id().as_str();
                if !["help", "version"].contains(&id) && arg.get_help().is_none() {
                    missing.push(format!("{path} --{id}"));
                }
            }
            for sub in cmd.get_subcommands() {
                stack.push((format!("{path} {}", sub.get_name()), sub.clone()));
            }
        }
        assert!(missing.is_empty(), "no description: {missing:#?}");
    }
}
