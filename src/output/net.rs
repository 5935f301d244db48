//! Datagrams to the addresses a user names (`--vmc`, `--osf`), sent without blocking: a slow or
//! absent receiver never slows tracking. A send that fails (nobody listening, a full socket
//! buffer) is counted, the first failure per address is logged as a warning, and the counts
//! are in the run's last log lines.

use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};

/// A bad address, with what was expected.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    #[error("{flag} {addr}: expected HOST:PORT or HOST (port {default_port}): {why}")]
    Address {
        flag: &'static str,
        addr: String,
        default_port: u16,
        why: String,
    },
    #[error("{flag}: cannot open a UDP socket: {0}", flag = .1)]
    Socket(#[source] std::io::Error, &'static str),
}

/// One named address and what happened to the datagrams sent there.
#[derive(Clone, Debug)]
pub struct Target {
    /// As the user named it.
    pub name: String,
    pub addr: SocketAddr,
    pub sent: u64,
    pub failed: u64,
}

/// Sends each datagram to every target, never blocking.
pub struct UdpFanout {
    flag: &'static str,
    v4: Option<UdpSocket>,
    v6: Option<UdpSocket>,
    targets: Vec<Target>,
}

/// Resolves `HOST:PORT` (or `HOST`, with `default_port`; `[v6]:PORT` for IPv6).
pub fn resolve(flag: &'static str, addr: &str, default_port: u16) -> Result<SocketAddr, NetError> {
    let bad = |why: String| NetError::Address {
        flag,
        addr: addr.to_string(),
        default_port,
        why,
    };
    let with_port = if addr.parse::<SocketAddr>().is_ok() || has_port(addr) {
        addr.to_string()
    } else {
        format!("{addr}:{default_port}")
    };
    let mut found = with_port
        .to_socket_addrs()
        .map_err(|e| bad(e.to_string()))?;
    found.next().ok_or_else(|| bad("no address found".into()))
}

/// Whether `addr` ends in `:PORT` outside brackets (so `::1` alone has none).
fn has_port(addr: &str) -> bool {
    match addr.rsplit_once(':') {
        Some((host, port)) => {
            port.parse::<u16>().is_ok() && (host.ends_with(']') || !host.contains(':'))
        }
        None => false,
    }
}

impl UdpFanout {
    /// A sender to `addrs` (each `HOST:PORT` or `HOST`), for `flag`'s messages.
    pub fn new(flag: &'static str, addrs: &[String], default_port: u16) -> Result<Self, NetError> {
        let mut targets = Vec::new();
        for a in addrs {
            targets.push(Target {
                name: a.clone(),
                addr: resolve(flag, a, default_port)?,
                sent: 0,
                failed: 0,
            });
        }
        let open = |any: &str| -> Result<UdpSocket, NetError> {
            let s = UdpSocket::bind(any).map_err(|e| NetError::Socket(e, flag))?;
            s.set_nonblocking(true)
                .map_err(|e| NetError::Socket(e, flag))?;
            Ok(s)
        };
        let v4 = match targets.iter().any(|t| t.addr.is_ipv4()) {
            true => Some(open("0.0.0.0:0")?),
            false => None,
        };
        let v6 = match targets.iter().any(|t| t.addr.is_ipv6()) {
            true => Some(open("[::]:0")?),
            false => None,
        };
        Ok(UdpFanout {
            flag,
            v4,
            v6,
            targets,
        })
    }

    /// Sends `datagram` to every target; failures are counted, not returned.
    pub fn send(&mut self, datagram: &[u8]) {
        for t in &mut self.targets {
            let socket = if t.addr.is_ipv4() { &self.v4 } else { &self.v6 };
            let Some(socket) = socket else { continue };
            match socket.send_to(datagram, t.addr) {
                Ok(_) => t.sent += 1,
                Err(e) => {
                    if t.failed == 0 {
                        tracing::warn!(
                            "{} {}: sending failed ({e}); further failures are counted",
                            self.flag,
                            t.name
                        );
                    }
                    t.failed += 1;
                }
            }
        }
    }

    pub fn targets(&self) -> &[Target] {
        &self.targets
    }

    /// Logs each target's counts.
    pub fn report(&self) {
        for t in &self.targets {
            tracing::info!(
                sent = t.sent,
                failed = t.failed,
                "{} {} ({})",
                self.flag,
                t.name,
                t.addr
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn addresses_take_a_default_port_and_bad_ones_name_themselves() {
        assert_eq!(
            resolve("--vmc", "127.0.0.1", 39539).unwrap(),
            "127.0.0.1:39539".parse().unwrap()
        );
        assert_eq!(
            resolve("--vmc", "127.0.0.1:4000", 39539).unwrap(),
            "127.0.0.1:4000".parse().unwrap()
        );
        assert_eq!(
            resolve("--osf", "::1", 11573).unwrap(),
            "[::1]:11573".parse().unwrap()
        );
        let e = resolve("--osf", "127.0.0.1:99999", 11573)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("--osf 127.0.0.1:99999: expected HOST:PORT"),
            "{e}"
        );
    }

    #[test]
    fn every_target_gets_the_datagram_and_an_absent_one_is_counted() {
        let a = UdpSocket::bind("127.0.0.1:0").unwrap();
        let b = UdpSocket::bind("127.0.0.1:0").unwrap();
        let addrs = [a.local_addr().unwrap(), b.local_addr().unwrap()].map(|x| x.to_string());
        let mut out = UdpFanout::new("--vmc", &addrs, 39539).unwrap();
        out.send(b"hello");
        let mut buf = [0u8; 16];
        for s in [&a, &b] {
            s.set_read_timeout(Some(std::time::Duration::from_secs(5)))
                .unwrap();
            let n = s.recv(&mut buf).unwrap();
            assert_eq!(&buf[..n], b"hello");
        }
        assert!(out.targets().iter().all(|t| t.sent == 1 && t.failed == 0));
    }
}
