//! `weaver-convert IN -o OUT.safetensors [--ema] [--dtype f32|bf16]`
//!
//! Turns a reference `checkpoint.pt` (or a plain state-dict `.pth` such as the action adapter's)
//! into a named safetensors file the daemon loads, without Python or torch on the robot PC.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, ValueEnum};
use weaver_checkpoint::convert::{convert_file_observed, ConvertOptions, OutDType};

#[derive(Debug, Clone, Copy, ValueEnum)]
enum DtypeArg {
    F32,
    Bf16,
}

#[derive(Debug, Parser)]
#[command(
    name = "weaver-convert",
    about = "Convert a WEAVER torch checkpoint (.pt/.pth) to safetensors"
)]
struct Args {
    /// Input torch zip archive: a training checkpoint.pt or a plain state-dict .pth.
    input: PathBuf,
    /// Output .safetensors path; config.yaml from beside the input is copied beside it.
    #[arg(short, long)]
    output: PathBuf,
    /// Write the EMA shadow weights (ema.shadow_params, paired by parameter order).
    #[arg(long)]
    ema: bool,
    /// Element type of the written floating-point tensors.
    #[arg(long, value_enum, default_value = "f32")]
    dtype: DtypeArg,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(msg) => {
            eprintln!("weaver-convert: error: {msg}");
            ExitCode::FAILURE
        }
    }
}

fn run(args: &Args) -> Result<(), String> {
    let opts = ConvertOptions {
        ema: args.ema,
        dtype: match args.dtype {
            DtypeArg::F32 => OutDType::F32,
            DtypeArg::Bf16 => OutDType::BF16,
        },
    };
    // A large checkpoint takes minutes to read: progress per tensor, then the write (terminal or
    // WEAVER_PROGRESS=1).
    let mib = |bytes: u64| bytes as f64 / (1 << 20) as f64;
    let size = std::fs::metadata(&args.input).map_or(0, |m| m.len());
    let label = format!(
        "weaver-convert: reading {} ({:.0} MiB)",
        args.input.display(),
        mib(size)
    );
    let mut reading: Option<tools::progress::Progress> = None;
    let conv = convert_file_observed(&args.input, &opts, &mut |p| {
        let bar = reading.get_or_insert_with(|| {
            tools::progress::Progress::new(&label, "tensors", p.total as u64)
        });
        bar.step(&format!("{:.0} MiB", mib(p.bytes)));
    })
    .map_err(|e| format!("{}: {e}", args.input.display()))?;
    if let Some(bar) = reading.as_mut() {
        bar.finish();
    }
    let mut progress = tools::progress::Progress::new("weaver-convert", "files", 1);
    progress.start(&format!("writing {}", args.output.display()));
    conv.write_safetensors(&args.output)
        .map_err(|e| e.to_string())?;
    progress.step("written");
    progress.finish();

    let cfg_src = args.input.with_file_name("config.yaml");
    let cfg_dst = args.output.with_file_name("config.yaml");
    let mut copied = None;
    if conv.config.is_some() && cfg_src.is_file() {
        // Converting in place (output beside input) must not truncate the source by copying onto itself.
        let same = match (cfg_src.canonicalize(), cfg_dst.canonicalize()) {
            (Ok(a), Ok(b)) => a == b,
            _ => false,
        };
        if !same {
            std::fs::copy(&cfg_src, &cfg_dst).map_err(|e| {
                format!(
                    "copying {} to {}: {e}",
                    cfg_src.display(),
                    cfg_dst.display()
                )
            })?;
        }
        copied = Some(cfg_dst);
    }

    print!("{}", conv.summary());
    println!("wrote: {}", args.output.display());
    if let Some(c) = copied {
        println!(
            "config: {} (also embedded as metadata `config`)",
            c.display()
        );
    }
    Ok(())
}
