//! Transport address strings (`udpin:HOST:PORT`, `serial:PATH:BAUD`, ...) in
//! the grammar users of rust-mavlink, pymavlink and MAVProxy already type.

use std::fmt;
use std::str::FromStr;

/// The grammar, quoted in every parse error so the user sees what is allowed.
pub const GRAMMAR: &str =
    "udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT or serial:PATH:BAUD";

/// Where a transport reads and writes MAVLink.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Endpoint {
    /// Bind `host:port` and answer whichever peers send to it.
    UdpIn { host: String, port: u16 },
    /// Send to the fixed address `host:port` from an ephemeral local port.
    UdpOut { host: String, port: u16 },
    /// Listen on `host:port` for TCP clients.
    TcpIn { host: String, port: u16 },
    /// Connect to the TCP server at `host:port`.
    TcpOut { host: String, port: u16 },
    /// A serial device (or pseudo-terminal) at `baud` bits per second.
    Serial { path: String, baud: u32 },
}

/// Why an address string was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EndpointError {
    /// The part before the first `:` is not one of the known transports.
    #[error("unknown transport {found:?} in {input:?}: expected {GRAMMAR}")]
    UnknownScheme {
        /// The scheme found.
        found: String,
        /// The whole input.
        input: String,
    },
    /// The address has no `:PORT` or `:BAUD` part.
    #[error("missing :PORT or :BAUD in {input:?}: expected {GRAMMAR}")]
    MissingSuffix {
        /// The whole input.
        input: String,
    },
    /// The host (or serial path) is empty.
    #[error("empty host or path in {input:?}: expected {GRAMMAR}")]
    EmptyHost {
        /// The whole input.
        input: String,
    },
    /// The port is not an integer in 0..=65535.
    #[error("bad port {found:?} in {input:?}: a port is an integer 0..=65535")]
    BadPort {
        /// The text found where the port was expected.
        found: String,
        /// The whole input.
        input: String,
    },
    /// The baud rate is not a positive integer.
    #[error("bad baud rate {found:?} in {input:?}: a baud rate is a positive integer")]
    BadBaud {
        /// The text found where the baud rate was expected.
        found: String,
        /// The whole input.
        input: String,
    },
}

impl Endpoint {
    /// `host:port` for the network variants, `None` for serial.
    pub fn host_port(&self) -> Option<(&str, u16)> {
        match self {
            Endpoint::UdpIn { host, port }
            | Endpoint::UdpOut { host, port }
            | Endpoint::TcpIn { host, port }
            | Endpoint::TcpOut { host, port } => Some((host, *port)),
            Endpoint::Serial { .. } => None,
        }
    }

    /// The same endpoint with another port (used to report the port the
    /// system picked when 0 was asked for). Serial endpoints are unchanged.
    pub fn with_port(&self, new_port: u16) -> Endpoint {
        let mut e = self.clone();
        match &mut e {
            Endpoint::UdpIn { port, .. }
            | Endpoint::UdpOut { port, .. }
            | Endpoint::TcpIn { port, .. }
            | Endpoint::TcpOut { port, .. } => *port = new_port,
            Endpoint::Serial { .. } => {}
        }
        e
    }

    /// The baud rate of a serial endpoint.
    pub fn baud(&self) -> Option<u32> {
        match self {
            Endpoint::Serial { baud, .. } => Some(*baud),
            _ => None,
        }
    }
}

impl FromStr for Endpoint {
    type Err = EndpointError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let owned = || input.to_string();
        // Without a ':' it is all scheme, and a known one lacks its suffix (below).
        let (scheme, rest) = input.split_once(':').unwrap_or((input, ""));
        if !["udpin", "udpout", "tcpin", "tcpout", "serial"].contains(&scheme) {
            return Err(EndpointError::UnknownScheme {
                found: scheme.to_string(),
                input: owned(),
            });
        }
        // The last ':' splits off the number so that hosts and paths may
        // themselves contain ':' (IPv6 literals, odd device names).
        let (head, tail) = rest
            .rsplit_once(':')
            .ok_or_else(|| EndpointError::MissingSuffix { input: owned() })?;
        if head.is_empty() {
            return Err(EndpointError::EmptyHost { input: owned() });
        }
        if scheme == "serial" {
            let baud = parse_number::<u32>(tail)
                .filter(|b| *b > 0)
                .ok_or_else(|| EndpointError::BadBaud {
                    found: tail.to_string(),
                    input: owned(),
                })?;
            return Ok(Endpoint::Serial {
                path: head.to_string(),
                baud,
            });
        }
        let port = parse_number::<u16>(tail).ok_or_else(|| EndpointError::BadPort {
            found: tail.to_string(),
            input: owned(),
        })?;
        let host = head.to_string();
        Ok(match scheme {
            "udpin" => Endpoint::UdpIn { host, port },
            "udpout" => Endpoint::UdpOut { host, port },
            "tcpin" => Endpoint::TcpIn { host, port },
            _ => Endpoint::TcpOut { host, port },
        })
    }
}

/// Digits only: `u16::from_str` also takes a leading `+`, which would break
/// the promise that `Display` prints back exactly what was parsed.
fn parse_number<T: FromStr>(s: &str) -> Option<T> {
    if s.is_empty() || !s.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    s.parse().ok()
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Endpoint::UdpIn { host, port } => write!(f, "udpin:{host}:{port}"),
            Endpoint::UdpOut { host, port } => write!(f, "udpout:{host}:{port}"),
            Endpoint::TcpIn { host, port } => write!(f, "tcpin:{host}:{port}"),
            Endpoint::TcpOut { host, port } => write!(f, "tcpout:{host}:{port}"),
            Endpoint::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn parses_each_kind() {
        assert_eq!(
            "udpin:0.0.0.0:14550".parse(),
            Ok(Endpoint::UdpIn {
                host: "0.0.0.0".into(),
                port: 14550
            })
        );
        assert_eq!(
            "udpout:127.0.0.1:14551".parse(),
            Ok(Endpoint::UdpOut {
                host: "127.0.0.1".into(),
                port: 14551
            })
        );
        assert_eq!(
            "serial:/dev/ttyUSB0:57600".parse(),
            Ok(Endpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 57600
            })
        );
        assert_eq!(
            "tcpout:localhost:5760".parse(),
            Ok(Endpoint::TcpOut {
                host: "localhost".into(),
                port: 5760
            })
        );
        assert_eq!(
            "tcpin:[::1]:5760".parse(),
            Ok(Endpoint::TcpIn {
                host: "[::1]".into(),
                port: 5760
            })
        );
    }

    #[test]
    fn errors_name_the_grammar() {
        for bad in [
            "udp:1.2.3.4:5",
            "udpin",
            "udpin:1.2.3.4",
            "udpin::5",
            "udpin:h:70000",
            "udpin:h:+5",
            "serial:/dev/x:0",
            "serial:/dev/x:fast",
            "",
        ] {
            let err = bad.parse::<Endpoint>().unwrap_err();
            let text = err.to_string();
            assert!(
                text.contains("udpin:HOST:PORT") || text.contains("integer"),
                "{bad}: {text}"
            );
        }
    }

    fn endpoint() -> impl Strategy<Value = Endpoint> {
        let host = "[a-z0-9.\\-]{1,20}|\\[[0-9a-f:]{2,12}\\]";
        prop_oneof![
            (host, any::<u16>()).prop_map(|(host, port)| Endpoint::UdpIn { host, port }),
            (host, any::<u16>()).prop_map(|(host, port)| Endpoint::UdpOut { host, port }),
            (host, any::<u16>()).prop_map(|(host, port)| Endpoint::TcpIn { host, port }),
            (host, any::<u16>()).prop_map(|(host, port)| Endpoint::TcpOut { host, port }),
            ("/dev/[a-zA-Z0-9/_:]{1,20}", 1..=4_000_000u32)
                .prop_map(|(path, baud)| Endpoint::Serial { path, baud }),
        ]
    }

    proptest! {
        #[test]
        fn display_round_trips(e in endpoint()) {
            let text = e.to_string();
            prop_assert_eq!(text.parse::<Endpoint>(), Ok(e));
        }

        #[test]
        fn parse_never_panics_and_reprints_what_it_accepts(s in "\\PC{0,40}") {
            if let Ok(e) = s.parse::<Endpoint>() {
                prop_assert_eq!(e.to_string(), s);
            }
        }
    }
}
