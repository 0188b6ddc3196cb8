//! Where a device is: `udp://HOST:PORT` or `serial:///dev/ttyACM0?baud=115200`.

use std::fmt;
use std::str::FromStr;

/// The baud rate of a `serial://` URL without `?baud=`.
pub const DEFAULT_BAUD: u32 = 115_200;

/// A parsed device address.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceUrl {
    /// A device answering UDP datagrams, one frame each.
    Udp {
        /// Host name or IP literal (IPv6 without brackets).
        host: String,
        /// UDP port, 1–65535.
        port: u16,
    },
    /// A device on a serial port (a USB CDC-ACM board, a UART, a pty).
    Serial {
        /// The device path, e.g. `/dev/ttyACM0`.
        path: String,
        /// Line speed (bit/s); USB CDC-ACM ignores it.
        baud: u32,
    },
}

/// Why a device URL was refused; each message names the rule broken.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DeviceUrlError {
    /// Neither `udp://` nor `serial://`.
    #[error("device URL '{0}': the scheme must be udp:// or serial:// (e.g. udp://127.0.0.1:9000, serial:///dev/ttyACM0?baud=115200)")]
    Scheme(String),
    /// `udp://` without `HOST:PORT`.
    #[error("device URL '{0}': udp:// needs HOST:PORT (e.g. udp://127.0.0.1:9000)")]
    UdpAddress(String),
    /// The port is not a number in 1–65535.
    #[error("device URL '{url}': the port must be a number in 1-65535, got '{port}'")]
    Port {
        /// The URL as given.
        url: String,
        /// The port text.
        port: String,
    },
    /// `serial://` without an absolute path.
    #[error(
        "device URL '{0}': serial:// needs an absolute device path (e.g. serial:///dev/ttyACM0)"
    )]
    SerialPath(String),
    /// `baud` is not a positive number.
    #[error("device URL '{url}': baud must be a positive whole number of bit/s, got '{baud}'")]
    Baud {
        /// The URL as given.
        url: String,
        /// The baud text.
        baud: String,
    },
    /// A query parameter other than `baud`, or any query on `udp://`.
    #[error("device URL '{url}': unknown parameter '{param}' (serial:// takes only baud=N; udp:// takes none)")]
    Param {
        /// The URL as given.
        url: String,
        /// The parameter.
        param: String,
    },
}

impl FromStr for DeviceUrl {
    type Err = DeviceUrlError;

    fn from_str(url: &str) -> Result<Self, Self::Err> {
        let owned = || url.to_string();
        if let Some(rest) = url.strip_prefix("udp://") {
            if let Some((_, q)) = rest.split_once('?') {
                return Err(DeviceUrlError::Param {
                    url: owned(),
                    param: q.to_string(),
                });
            }
            let rest = rest.trim_end_matches('/');
            let Some((host, port)) = rest.rsplit_once(':') else {
                return Err(DeviceUrlError::UdpAddress(owned()));
            };
            // IPv6 literals come bracketed: [::1]:9000.
            let host = host
                .strip_prefix('[')
                .and_then(|h| h.strip_suffix(']'))
                .unwrap_or(host);
            if host.is_empty() {
                return Err(DeviceUrlError::UdpAddress(owned()));
            }
            let port = match port.parse::<u16>() {
                Ok(p) if p > 0 => p,
                _ => {
                    return Err(DeviceUrlError::Port {
                        url: owned(),
                        port: port.to_string(),
                    })
                }
            };
            return Ok(DeviceUrl::Udp {
                host: host.to_string(),
                port,
            });
        }
        if let Some(rest) = url.strip_prefix("serial://") {
            let (path, query) = rest.split_once('?').unwrap_or((rest, ""));
            if !path.starts_with('/') || path.len() < 2 {
                return Err(DeviceUrlError::SerialPath(owned()));
            }
            let mut baud = DEFAULT_BAUD;
            for param in query.split('&').filter(|p| !p.is_empty()) {
                match param.split_once('=') {
                    Some(("baud", b)) => {
                        baud = match b.parse::<u32>() {
                            Ok(n) if n > 0 => n,
                            _ => {
                                return Err(DeviceUrlError::Baud {
                                    url: owned(),
                                    baud: b.to_string(),
                                })
                            }
                        }
                    }
                    _ => {
                        return Err(DeviceUrlError::Param {
                            url: owned(),
                            param: param.to_string(),
                        })
                    }
                }
            }
            return Ok(DeviceUrl::Serial {
                path: path.to_string(),
                baud,
            });
        }
        Err(DeviceUrlError::Scheme(owned()))
    }
}

impl fmt::Display for DeviceUrl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceUrl::Udp { host, port } if host.contains(':') => {
                write!(f, "udp://[{host}]:{port}")
            }
            DeviceUrl::Udp { host, port } => write!(f, "udp://{host}:{port}"),
            DeviceUrl::Serial { path, baud } => write!(f, "serial://{path}?baud={baud}"),
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;

    fn parse(s: &str) -> Result<DeviceUrl, DeviceUrlError> {
        s.parse()
    }

    #[test]
    fn good_urls_parse_and_print_back() {
        let udp = parse("udp://127.0.0.1:9000").unwrap();
        assert_eq!(
            udp,
            DeviceUrl::Udp {
                host: "127.0.0.1".into(),
                port: 9000
            }
        );
        let v6 = parse("udp://[::1]:9000").unwrap();
        assert_eq!(
            v6,
            DeviceUrl::Udp {
                host: "::1".into(),
                port: 9000
            }
        );
        let serial = parse("serial:///dev/ttyACM0?baud=921600").unwrap();
        assert_eq!(
            serial,
            DeviceUrl::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 921_600
            }
        );
        assert_eq!(
            parse("serial:///dev/pts/7").unwrap(),
            DeviceUrl::Serial {
                path: "/dev/pts/7".into(),
                baud: DEFAULT_BAUD
            }
        );
        for u in [udp, v6, serial] {
            assert_eq!(parse(&u.to_string()).unwrap(), u);
        }
    }

    #[test]
    fn bad_urls_name_the_rule() {
        let cases = [
            ("tcp://127.0.0.1:9000", "scheme must be udp:// or serial://"),
            ("udp://127.0.0.1", "needs HOST:PORT"),
            ("udp://:9000", "needs HOST:PORT"),
            (
                "udp://127.0.0.1:0",
                "port must be a number in 1-65535, got '0'",
            ),
            ("udp://127.0.0.1:70000", "got '70000'"),
            ("udp://127.0.0.1:9000?baud=1", "unknown parameter 'baud=1'"),
            ("serial://dev/ttyACM0", "absolute device path"),
            ("serial:///dev/ttyACM0?baud=fast", "got 'fast'"),
            ("serial:///dev/ttyACM0?baud=0", "got '0'"),
            (
                "serial:///dev/ttyACM0?parity=even",
                "unknown parameter 'parity=even'",
            ),
        ];
        for (url, needle) in cases {
            let e = parse(url).unwrap_err().to_string();
            assert!(e.contains(needle), "{url}: {e}");
            assert!(e.contains(url), "the message quotes the URL: {e}");
        }
    }
}
