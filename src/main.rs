//! The `facetrack` command line. Records go to stdout or files; logs go to stderr.

use clap::{Parser, Subcommand};
use facetrack::{builder, model, output, synth};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "facetrack", version, about = "Real-time 3D face tracking by analysis-by-synthesis")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect, show or rebuild the face model.
    Model {
        #[command(subcommand)]
        command: ModelCommand,
    },
    /// Render a video of a random person with exact ground truth per frame.
    Synth(synth::SynthArgs),
}

#[derive(Subcommand)]
enum ModelCommand {
    /// What the embedded model holds.
    Info {
        /// Print JSON.
        #[arg(long)]
        json: bool,
    },
    /// Render a contact sheet of the model's modes to a PNG.
    Show {
        #[arg(long)]
        out: PathBuf,
    },
    /// Rebuild the model file from the raw data (deterministic).
    Build {
        /// The ICT-FaceKit folder.
        #[arg(long, default_value = "../shared/ict-facekit")]
        ict: PathBuf,
        /// The Face Research Lab London set folder.
        #[arg(long, default_value = "../shared/faces-london")]
        faces: PathBuf,
        /// Where to write the model file.
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("facetrack: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Model { command } => match command {
            ModelCommand::Info { json } => {
                let m = model::embedded()?;
                let info = serde_json::json!({
                    "vertices": m.n_vertices(),
                    "triangles": m.triangles.len(),
                    "identity_modes": m.identity.len(),
                    "expression_modes": m.expression.len(),
                    "expression_names": m.expression_names,
                    "texture_modes": m.texture.modes.len(),
                    "texture_size": [m.texture.mean.width, m.texture.mean.height],
                    "texture_explained_variance": m.texture.explained.iter().sum::<f32>(),
                    "landmarks": m.landmarks.len(),
                    "units": "cm",
                    "file_bytes": model::EMBEDDED_MODEL.len(),
                    "credits": m.credits,
                });
                if json {
                    println!("{}", serde_json::to_string_pretty(&info)?);
                } else {
                    println!(
                        "facetrack model: {} vertices, {} triangles, {} identity modes, {} expressions, {} texture modes ({}x{} texels), {} landmarks",
                        m.n_vertices(),
                        m.triangles.len(),
                        m.identity.len(),
                        m.expression.len(),
                        m.texture.modes.len(),
                        m.texture.mean.width,
                        m.texture.mean.height,
                        m.landmarks.len()
                    );
                    println!("{}", m.credits);
                }
            }
            ModelCommand::Show { out } => {
                let m = model::embedded()?;
                let (w, h, rgb) = output::sheet::render_sheet(&m)?;
                image::save_buffer(&out, &rgb, w, h, image::ExtendedColorType::Rgb8)
                    .map_err(|e| format!("{}: cannot write PNG: {e}", out.display()))?;
                tracing::info!(path = %out.display(), "wrote contact sheet");
            }
            ModelCommand::Build { ict, faces, out } => {
                let (m, report) = builder::build(&ict, &faces)?;
                let bytes = model::format::encode(&m);
                std::fs::write(&out, &bytes).map_err(|e| format!("{}: cannot write: {e}", out.display()))?;
                eprintln!(
                    "wrote {} ({} bytes): {} vertices, {} triangles; texture from {} photos ({} held out), landmark fit median rms {:.2} px",
                    out.display(),
                    bytes.len(),
                    report.vertices,
                    report.triangles,
                    report.texture.photos_used,
                    report.texture.held_out,
                    report.texture.median_fit_rms_px
                );
                for (k, e) in &report.texture.explained_cumulative {
                    eprintln!("  texture modes 1..{k}: {:.1} % of the variance", 100.0 * e);
                }
                eprintln!(
                    "  held-out photos, rms colour error over seen texels: mean only {:.4}, with the modes {:.4}",
                    report.texture.heldout_rms_mean_only, report.texture.heldout_rms_model
                );
            }
        },
        Command::Synth(args) => synth::run(&args)?,
    }
    Ok(())
}
