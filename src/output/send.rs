//! The network outputs of `track` (`--osf`, `--vmc`): each record encoded once per protocol and
//! sent to every address named for it, without blocking ([`super::net`]). They send the
//! calibrated expression weights (`--calibrate-neutral`) once there are any, the raw ones
//! before. A record that a protocol cannot encode is skipped for it (the first such with a
//! warning) and counted; tracking goes on.

use super::net::{NetError, UdpFanout};
use super::osf::{OSF_PACKET_BYTES, OsfEncoder, OsfError};
use super::record::FrameRecord;
use crate::model::FaceModel;

/// OpenSeeFace's receivers' default port.
pub const OSF_DEFAULT_PORT: u16 = 11573;

/// The network outputs a run asks for.
pub struct NetOutputs {
    osf: Option<Osf>,
    /// The record with its calibrated weights in `expression` (reused).
    calibrated: FrameRecord,
}

struct Osf {
    out: UdpFanout,
    encoder: OsfEncoder,
    packet: Box<[u8; OSF_PACKET_BYTES]>,
    failed: u64,
}

/// Why the outputs could not be set up.
#[derive(Debug, thiserror::Error)]
pub enum SendError {
    #[error(transparent)]
    Net(#[from] NetError),
    #[error("--osf: {0}")]
    Osf(#[from] OsfError),
}

impl NetOutputs {
    /// Outputs to `osf` (each `HOST[:PORT]`); none when the list is empty.
    pub fn new(model: &FaceModel, osf: &[String]) -> Result<NetOutputs, SendError> {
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
            calibrated: FrameRecord::default(),
        })
    }

    /// Whether any output was asked for.
    pub fn any(&self) -> bool {
        self.osf.is_some()
    }

    /// Encodes `rec` and sends it to every output.
    pub fn send(&mut self, rec: &FrameRecord) {
        let rec = match &rec.expression_calibrated {
            Some(cal) => {
                self.calibrated.clone_from(rec);
                self.calibrated.expression.clone_from(&Some(cal.clone()));
                &self.calibrated
            }
            None => rec,
        };
        if let Some(o) = &mut self.osf {
            match o.encoder.encode(rec, 0, &mut o.packet) {
                Ok(true) => o.out.send(&o.packet[..]),
                // No face: OpenSeeFace sends nothing.
                Ok(false) => {}
                Err(e) => {
                    if o.failed == 0 {
                        tracing::warn!(
                            "--osf: frame {}: {e}; such frames are skipped and counted",
                            rec.frame
                        );
                    }
                    o.failed += 1;
                }
            }
        }
    }

    /// Logs what each output sent and failed to.
    pub fn report(&self) {
        if let Some(o) = &self.osf {
            o.out.report();
            if o.failed > 0 {
                tracing::warn!(frames = o.failed, "--osf: frames that could not be encoded");
            }
        }
    }
}
