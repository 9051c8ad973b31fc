//! `irl health`: the server's grpc.health.v1 status.

use anyhow::bail;
use tonic_health::pb::health_check_response::ServingStatus;

use crate::remote::{Remote, answer, channel};

/// Prints the status; exits 0 only if the server serves.
pub(crate) async fn command(remote: &Remote) -> anyhow::Result<()> {
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel(remote).await?);
    let request = tonic_health::pb::HealthCheckRequest { service: String::new() };
    let reply = answer(remote, "health", health.check(request)).await?;
    let status = ServingStatus::try_from(reply.status).unwrap_or_default();
    println!("{}", status.as_str_name());
    if status != ServingStatus::Serving {
        bail!("{} is not serving", remote.url);
    }
    Ok(())
}
