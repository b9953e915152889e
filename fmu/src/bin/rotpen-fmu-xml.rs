//! Prints what the FMU packer needs, generated from the unit tables:
//!
//! ```text
//! rotpen-fmu-xml --list              unit names, one a line
//! rotpen-fmu-xml UNIT VERSION        modelDescription.xml of UNIT for VERSION (2 or 3)
//! rotpen-fmu-xml --platform VERSION  binaries/ folder name for this platform
//! ```

use rotpen_fmu::{by_name, model_description, specs, FmiVersion};
use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage =
        "usage: rotpen-fmu-xml --list | --platform VERSION | UNIT VERSION   (VERSION: 2 or 3)";
    match args
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .as_slice()
    {
        ["--list"] => {
            for s in specs() {
                match s {
                    Ok(s) => println!("{}", s.name()),
                    Err(e) => {
                        eprintln!("invalid unit table: {e}");
                        return ExitCode::FAILURE;
                    }
                }
            }
            ExitCode::SUCCESS
        }
        ["--platform", v] => match FmiVersion::parse(v) {
            Some(v) => {
                println!("{}", v.platform_dir());
                ExitCode::SUCCESS
            }
            None => {
                eprintln!("{usage}");
                ExitCode::FAILURE
            }
        },
        [unit, v] => {
            let (Some(spec), Some(version)) = (by_name(unit), FmiVersion::parse(v)) else {
                eprintln!("unknown unit {unit:?} or version {v:?}\n{usage}");
                return ExitCode::FAILURE;
            };
            match model_description(spec, version) {
                Ok(xml) => {
                    print!("{xml}");
                    ExitCode::SUCCESS
                }
                Err(e) => {
                    eprintln!("{e}");
                    ExitCode::FAILURE
                }
            }
        }
        _ => {
            eprintln!("{usage}");
            ExitCode::FAILURE
        }
    }
}
