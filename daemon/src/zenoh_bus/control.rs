//! The control queryable: a Zenoh query on `<domain>/<namespace>/control` whose payload is one
//! control-protocol request (`set`, `get`, `wait`, `status`, `params`, as on the control
//! socket) is answered with the same JSON the socket would send. A `get` on
//! `0/*/control` reaches every camera of a fleet at once.
//!
//! Zenoh is a network transport: a write (`set`) must carry the token that HTTP writes
//! need (`[control] token`), and with no token configured writes are refused. Reads need no
//! token. Each query is served in its own task, at most [`MAX_PENDING`] at once (a `wait`
//! may take up to its frame); one more is answered `queue_full` at once.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use serde::Serialize;
use serde_json::{Value, json};
use tokio::sync::{Semaphore, watch};
use zenoh::query::Query;

use crate::api::CameraLink;
use crate::api::ops::{self, OpError};
use crate::api::protocol::{Op, RequestId, code, parse_request, token_matches};

/// Queries served at once; more are refused until one is answered.
pub const MAX_PENDING: usize = 256;

/// The queryable's counters, for the status.
#[derive(Debug, Default, Serialize)]
pub struct ControlStats {
    pub queries: AtomicU64,
    pub refused: AtomicU64,
}

/// What the queryable answers with.
pub struct ControlService {
    pub link: Arc<CameraLink>,
    /// `[control] token`: writes must carry it.
    pub token: Option<String>,
    pub stats: Arc<ControlStats>,
    /// The recorder, if recording is on.
    pub record: Option<Arc<dyn crate::api::RecordControl>>,
}

impl ControlService {
    fn authorize(&self, op: &Op, given: Option<&str>) -> Result<(), OpError> {
        let write = op.is_write();
        match (self.token.as_deref(), given) {
            (Some(expected), Some(given)) if token_matches(expected, given) => Ok(()),
            (Some(_), Some(_)) => Err(OpError::new(code::UNAUTHORIZED, "wrong token")),
            (_, _) if !write => Ok(()),
            (None, _) => Err(OpError::new(
                code::UNAUTHORIZED,
                "writes over Zenoh need a token, and none is configured ([control] token)",
            )),
            (Some(_), None) => Err(OpError::new(
                code::UNAUTHORIZED,
                "writes over Zenoh must carry the configured \"token\"",
            )),
        }
    }

    /// The answer to one request, as the control socket would write it (without its newline).
    pub async fn answer(&self, request: &[u8]) -> Value {
        self.stats.queries.fetch_add(1, Ordering::Relaxed);
        let request = match parse_request(request) {
            Ok(request) => request,
            Err(e) => {
                self.stats.refused.fetch_add(1, Ordering::Relaxed);
                return ops::response(&e.id.clone(), Err(OpError::from(e)));
            }
        };
        let id = request.id;
        if let Err(e) = self.authorize(&request.op, request.token.as_deref()) {
            self.stats.refused.fetch_add(1, Ordering::Relaxed);
            return ops::response(&id, Err(e));
        }
        let camera = self.link.camera();
        let result = match request.op {
            Op::Set(set) => ops::set(&self.link, &set).await,
            Op::Get(get) => ops::get(&self.link, &get).await,
            Op::Wait(wait) => ops::wait(camera, &wait).await,
            Op::Params { all } => Ok(ops::param_table(all)),
            Op::Status {} => Ok(json!({
                "camera": camera.status().report(),
                "ports": ops::port_clocks(camera),
            })),
            op @ (Op::RecordStart(_) | Op::RecordStop(_) | Op::RecordStatus { .. }) => {
                ops::record(self.record.as_deref(), &op).await
            }
            Op::Subscribe(_) | Op::Unsubscribe {} => Err(OpError::new(
                code::BAD_REQUEST,
                "subscriptions are a control-socket op; over Zenoh, subscribe to the topics",
            )),
        };
        if result.is_err() {
            self.stats.refused.fetch_add(1, Ordering::Relaxed);
        }
        ops::response(&id, result)
    }
}

fn payload(query: &Query) -> Vec<u8> {
    query
        .payload()
        .map(|p| p.to_bytes().into_owned())
        .unwrap_or_default()
}

async fn reply(query: &Query, answer: &Value) {
    let bytes = serde_json::to_vec(answer).unwrap_or_else(|_| b"{}".to_vec());
    if let Err(e) = query.reply(query.key_expr().clone(), bytes).await {
        tracing::debug!(error = %e, "Zenoh control reply failed");
    }
}

/// Serves the queryable's queries until `stop` fires.
pub async fn serve(
    queryable: zenoh::query::Queryable<zenoh::handlers::FifoChannelHandler<Query>>,
    service: Arc<ControlService>,
    stop: watch::Receiver<bool>,
) {
    let pending = Arc::new(Semaphore::new(MAX_PENDING));
    loop {
        let query = tokio::select! {
            query = queryable.recv_async() => match query {
                Ok(query) => query,
                Err(_) => return,
            },
            () = super::stopped(stop.clone()) => return,
        };
        let Ok(permit) = pending.clone().try_acquire_owned() else {
            service.stats.refused.fetch_add(1, Ordering::Relaxed);
            let error = OpError::new(
                code::QUEUE_FULL,
                format!("at most {MAX_PENDING} control queries are served at once"),
            );
            reply(&query, &ops::response(&RequestId::none(), Err(error))).await;
            continue;
        };
        let service = service.clone();
        let stop = stop.clone();
        tokio::spawn(async move {
            let request = payload(&query);
            tokio::select! {
                answer = service.answer(&request) => reply(&query, &answer).await,
                // A pending wait ends with the daemon (the querier sees its query end).
                () = super::stopped(stop.clone()) => {}
            }
            drop(permit);
        });
    }
}
