//! Serving the daemon: the listening socket (loopback unless told; beyond
//! it with TLS or `--insecure`), the gRPC server with its services, and its stop: on SIGINT, SIGTERM, SIGHUP
//! or SIGQUIT the control loop retracts everything at once (a running trial
//! is aborted), and when the loop has died the daemon exits non-zero.

use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use tokio::sync::Notify;

use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::service::Routes;
use tonic::transport::{Identity, ServerTlsConfig};

use super::service::RobotService;
use crate::link::services::robot_control_server::RobotControlServer;

/// Whether the daemon may listen on `addr`: beyond loopback only with TLS,
/// or when told `--insecure` (the token then crosses the network in clear).
pub fn check_exposure(addr: SocketAddr, tls: bool, insecure: bool) -> Result<(), String> {
    if addr.ip().is_loopback() || tls || insecure {
        return Ok(());
    }
    Err(format!(
        "listening on {addr}, beyond this computer, without TLS would send the token in clear: give --tls-cert and --tls-key, or --insecure on a network only the lab uses"
    ))
}

/// The daemon's TLS identity from a PEM certificate (chain) and its key.
pub fn tls_config(cert: &Path, key: &Path) -> Result<ServerTlsConfig, String> {
    let read = |path: &Path, what: &str| {
        std::fs::read(path)
            .map_err(|err| format!("cannot read the TLS {what} {}: {err}", path.display()))
    };
    let identity = Identity::from_pem(read(cert, "certificate")?, read(key, "key")?);
    Ok(ServerTlsConfig::new().identity(identity))
}

/// Binds `addr` (port 0: a free one) and says where on stdout, flushed, so
/// that a script can read the port.
pub async fn bind(addr: SocketAddr) -> std::io::Result<TcpListener> {
    let listener = TcpListener::bind(addr).await?;
    let local = listener.local_addr()?;
    println!("listening on {local}");
    use std::io::Write;
    std::io::stdout().flush()?;
    Ok(listener)
}

/// The routes of the control service, to which others can be added.
pub fn routes(control: RobotService) -> Routes {
    Routes::new(RobotControlServer::new(control))
}

/// How long the streams of trials in flight get to end after a stop.
const DRAIN: Duration = Duration::from_millis(500);
/// How long a daemon whose control loop died keeps answering (Status and
/// Hello say faulted, trials are refused) before it exits.
const DEAD_GRACE: Duration = Duration::from_secs(1);

/// Why the daemon stopped serving.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Transport(#[from] tonic::transport::Error),
    /// The control loop died: the daemon exits non-zero for its supervisor.
    #[error("{0}")]
    LoopDied(String),
}

/// Serves `routes` on `listener` until SIGINT, SIGTERM, SIGHUP or SIGQUIT,
/// or until the control loop of `control` dies. The first signal stops the
/// loop at once (a running trial is aborted, reason shutdown, and every
/// actuator retracted at its next step); the streams in flight then get
/// [`DRAIN`] to end, and a second signal ends them at once.
pub async fn serve(
    listener: TcpListener,
    tls: Option<ServerTlsConfig>,
    routes: Routes,
    control: RobotService,
) -> Result<(), ServeError> {
    let stopped = Arc::new(Notify::new());
    let stopping = {
        let stopped = Arc::clone(&stopped);
        let control = control.clone();
        async move {
            tokio::select! {
                name = signal_named() => {
                    eprintln!("{name}: stopping, every actuator retracted now");
                }
                why = died(&control) => {
                    eprintln!("stopping: {why}");
                    tokio::time::sleep(DEAD_GRACE).await;
                }
            }
            control.controller().stop();
            stopped.notify_one();
        }
    };
    let mut builder = tonic::transport::Server::builder();
    if let Some(tls) = tls {
        builder = builder.tls_config(tls)?;
    }
    let server = builder
        .add_routes(routes)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), stopping);
    tokio::pin!(server);
    let drained = async {
        stopped.notified().await;
        tokio::select! {
            () = tokio::time::sleep(DRAIN) => {
                eprintln!("stopping: streams still open after {} ms, closed", DRAIN.as_millis());
            }
            name = signal_named() => eprintln!("{name} again: stopping at once"),
        }
    };
    tokio::select! {
        served = &mut server => served?,
        () = drained => {}
    }
    match control.controller().died() {
        Some(why) => Err(ServeError::LoopDied(why)),
        None => Ok(()),
    }
}

/// Once the control loop has died: why.
async fn died(control: &RobotService) -> String {
    loop {
        if let Some(why) = control.controller().died() {
            return why;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// The next SIGINT, SIGTERM, SIGHUP or SIGQUIT, by name.
pub async fn signal_named() -> &'static str {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        let streams = (
            signal(SignalKind::interrupt()),
            signal(SignalKind::terminate()),
            signal(SignalKind::hangup()),
            signal(SignalKind::quit()),
        );
        let (Ok(mut int), Ok(mut term), Ok(mut hup), Ok(mut quit)) = streams else {
            eprintln!("warning: cannot watch SIGTERM, SIGHUP and SIGQUIT; Ctrl-C stops the daemon");
            let _ = tokio::signal::ctrl_c().await;
            return "SIGINT";
        };
        tokio::select! {
            _ = int.recv() => "SIGINT",
            _ = term.recv() => "SIGTERM",
            _ = hup.recv() => "SIGHUP",
            _ = quit.recv() => "SIGQUIT",
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
        "Ctrl-C"
    }
}
