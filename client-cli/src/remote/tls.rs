//! TLS to an `https://` lab server: the roots its certificate is checked against (the web's,
//! plus the lab's own CA from `--ca-cert`), and the TLS stream under a `wss://` WebSocket.
//! reqwest does the same for requests with the same CA file.

use std::io::{self, Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::sync::Arc;

use anyhow::{anyhow, Context as _};
use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, ServerName};

use crate::CliError;

/// The certificates of a CA file (PEM), at least one; a usage error names the file.
pub fn ca_certificates(path: &Path) -> Result<Vec<CertificateDer<'static>>, CliError> {
    let bad = |why: String| CliError::usage(format!("--ca-cert {}: {why}", path.display()));
    let certs = CertificateDer::pem_file_iter(path)
        .map_err(|e| bad(e.to_string()))?
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| bad(e.to_string()))?;
    if certs.is_empty() {
        return Err(bad("no CERTIFICATE block in the file".into()));
    }
    Ok(certs)
}

/// ring, the provider reqwest's and zenoh's TLS use here.
// rustls marks it deprecated for lacking the post-quantum key exchange of aws-lc-rs, whose
// C build this workspace avoids.
#[allow(deprecated)]
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

/// The client configuration for WebSockets: the web's roots and `extra` (the lab's CA).
pub fn client_config(
    extra: &[CertificateDer<'static>],
) -> Result<Arc<rustls::ClientConfig>, CliError> {
    let mut roots = rustls::RootCertStore::empty();
    roots.extend(webpki_roots::TLS_SERVER_ROOTS.iter().cloned());
    for c in extra {
        roots
            .add(c.clone())
            .map_err(|e| CliError::usage(format!("--ca-cert: {e}")))?;
    }
    let config = rustls::ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .map_err(|e| anyhow!("TLS: {e}"))?
        .with_root_certificates(roots)
        .with_no_client_auth();
    Ok(Arc::new(config))
}

/// The connection under a WebSocket: plain TCP to an `http://` server, TLS to `https://`.
pub enum Conn {
    /// `ws://`.
    Plain(TcpStream),
    /// `wss://`.
    Tls(Box<rustls::StreamOwned<rustls::ClientConnection, TcpStream>>),
}

impl Conn {
    /// TLS over `tcp` to `host` (the name its certificate must carry); the handshake runs
    /// with the first read or write.
    pub fn tls(
        config: Arc<rustls::ClientConfig>,
        host: &str,
        tcp: TcpStream,
    ) -> Result<Conn, CliError> {
        // An IPv6 literal is `[::1]` in a URL, `::1` in a certificate.
        let name = host.trim_start_matches('[').trim_end_matches(']');
        let name = ServerName::try_from(name.to_string())
            .map_err(|e| CliError::usage(format!("--server host '{host}': {e}")))?;
        let conn = rustls::ClientConnection::new(config, name).context("TLS")?;
        Ok(Conn::Tls(Box::new(rustls::StreamOwned::new(conn, tcp))))
    }

    fn tcp(&self) -> &TcpStream {
        match self {
            Conn::Plain(t) => t,
            Conn::Tls(s) => s.get_ref(),
        }
    }

    /// Switches the socket between blocking and non-blocking reads.
    pub fn set_nonblocking(&self, on: bool) -> io::Result<()> {
        self.tcp().set_nonblocking(on)
    }
}

impl Read for Conn {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        match self {
            Conn::Plain(t) => t.read(buf),
            Conn::Tls(s) => s.read(buf),
        }
    }
}

impl Write for Conn {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match self {
            Conn::Plain(t) => t.write(buf),
            Conn::Tls(s) => s.write(buf),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match self {
            Conn::Plain(t) => t.flush(),
            Conn::Tls(s) => s.flush(),
        }
    }
}
