//! The network outputs of `track` (`--osf`, [`super::osf`]; `--vmc`, [`super::vmc`]): each record encoded once per protocol and
//! sent to every address named for it, without blocking ([`super::net`]). They send the
//! calibrated expression weights (`--calibrate-neutral`) once there are any, the raw ones
//! before. A record that a protocol cannot encode is skipped for it (the first such with a
//! warning) and counted; tracking goes on.

use super::net::{NetError, UdpFanout};
use super::osf::{OSF_PACKET_BYTES, OsfEncoder, OsfError};
use super::record::FrameRecord;
use super::vmc::{VmcEncoder, VmcError, VmcOptions};
use crate::model::FaceModel;

/// OpenSeeFace's receivers' default port.
pub const OSF_DEFAULT_PORT: u16 = 11573;

/// The network outputs a run asks for.
pub struct NetOutputs {
    osf: Option<Osf>,
    vmc: Option<Vmc>,
    /// The record with its calibrated weights in `expression` (reused).
    calibrated: FrameRecord,
}

struct Osf {
    out: UdpFanout,
    encoder: OsfEncoder,
    packet: Box<[u8; OSF_PACKET_BYTES]>,
    failed: u64,
}

struct Vmc {
    out: UdpFanout,
    encoder: VmcEncoder,
    failed: u64,
}

/// Why the outputs could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    #[error(transparent)]
    Net(#[from] NetError),
    #[error("--osf: {0}")]
    Osf(#[from] OsfError),
    #[error("--vmc: {0}")]
    Vmc(#[from] VmcError),
}

impl NetOutputs {
    /// Outputs to `osf` and `vmc` (each `HOST[:PORT]`; none for an empty list), the VMC one
    /// mirrored when `mirror`.
    pub fn new(
        model: &FaceModel,
        osf: &[String],
        vmc: &[String],
        mirror: bool,
    ) -> Result<NetOutputs, SendError> {
        let vmc = match vmc.is_empty() {
            true => None,
            false => Some(Vmc {
                out: UdpFanout::new("--vmc", vmc, super::vmc::DEFAULT_PORT)?,
                encoder: VmcEncoder::new(VmcOptions { mirror }),
                failed: 0,
            }),
        };
        let osf = match osf.is_empty() {
            true => None,
            false => Some(Osf {
                out: UdpFanout::new("--osf", osf, OSF_DEFAULT_PORT)?,
                encoder: OsfEncoder::new(model)?,
                packet: Box::new([0; OSF_PACKET_BYTES]),
                failed: 0,
            }),
        };
        Ok(NetOutputs {
            osf,
            vmc,
            calibrated: FrameRecord::default(),
        })
    }

    /// Whether any output was asked for.
    pub fn any(&self) -> bool {
        self.osf.is_some() || self.vmc.is_some()
    }

    /// Encodes `rec` and sends it to every output; VMC's head position is the offset from
    /// `neutral_t_cm` (camera cm), or from the first tracked frame's position without.
    pub fn send(&mut self, rec: &FrameRecord, neutral_t_cm: Option<[f32; 3]>) {
        if let Some(v) = &mut self.vmc {
            match v
                .encoder
                .encode(rec, rec.expression_calibrated.as_ref(), neutral_t_cm)
            {
                Ok(datagram) => v.out.send(datagram),
                Err(e) => warn_once("--vmc", rec.frame, &e, &mut v.failed),
            }
        }
        let rec = if rec.expression_calibrated.is_some() {
            let c = &mut self.calibrated;
            c.clone_from(rec);
            c.expression.clone_from(&c.expression_calibrated);
            &self.calibrated
        } else {
            rec
        };
        if let Some(o) = &mut self.osf {
            match o.encoder.encode(rec, 0, &mut o.packet) {
                Ok(true) => o.out.send(&o.packet[..]),
                // No face: OpenSeeFace sends nothing.
                Ok(false) => {}
                Err(e) => warn_once("--osf", rec.frame, &e, &mut o.failed),
            }
        }
    }

    /// Logs what each output sent and failed to.
    pub fn report(&self) {
        if let Some(v) = &self.vmc {
            v.out.report();
            if v.failed > 0 {
                tracing::warn!(frames = v.failed, "--vmc: frames that could not be encoded");
            }
        }
        if let Some(o) = &self.osf {
            o.out.report();
            if o.failed > 0 {
                tracing::warn!(frames = o.failed, "--osf: frames that could not be encoded");
            }
        }
    }
}

/// Counts a frame an output could not encode, with a warning for the first.
fn warn_once(flag: &str, frame: u64, e: &dyn std::fmt::Display, failed: &mut u64) {
    if *failed == 0 {
        tracing::warn!("{flag}: frame {frame}: {e}; such frames are skipped and counted");
    }
    *failed += 1;
}
