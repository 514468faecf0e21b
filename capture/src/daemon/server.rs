//! Serving the daemon: the listening socket (loopback unless told), the
//! gRPC server with its services, and a clean stop on SIGINT or SIGTERM
//! (the control loop retracts everything as it ends).

use std::net::SocketAddr;

use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::service::Routes;

use super::service::RobotService;
use crate::link::services::robot_control_server::RobotControlServer;

/// Binds `addr` (port 0: a free one) and says where on stdout, flushed, so
/// that a script can read the port.
pub async fn bind(addr: SocketAddr) -> std::io::Result<TcpListener> {
    let listener = TcpListener::bind(addr).await?;
    let local = listener.local_addr()?;
    println!("listening on {local}");
    use std::io::Write;
    std::io::stdout().flush()?;
    if !local.ip().is_loopback() {
        eprintln!(
            "warning: listening on {local}, beyond this computer: anyone on the network with the token can drive the robot"
        );
    }
    Ok(listener)
}

/// The routes of the control service, to which others can be added.
pub fn routes(control: RobotService) -> Routes {
    Routes::new(RobotControlServer::new(control))
}

/// Serves `routes` on `listener` until SIGINT or SIGTERM.
pub async fn serve(listener: TcpListener, routes: Routes) -> Result<(), tonic::transport::Error> {
    tonic::transport::Server::builder()
        .add_routes(routes)
        .serve_with_incoming_shutdown(TcpListenerStream::new(listener), stop_signal())
        .await
}

/// The first SIGINT or SIGTERM.
async fn stop_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match (
            signal(SignalKind::interrupt()),
            signal(SignalKind::terminate()),
        ) {
            (Ok(mut int), Ok(mut term)) => {
                tokio::select! {
                    _ = int.recv() => {}
                    _ = term.recv() => {}
                }
            }
            _ => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
    eprintln!("stopping: retracting every actuator");
}
