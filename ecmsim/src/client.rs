//! A Rust client of the ECMSim protocol (used by the tests and `ecmsim bench step`).

use std::borrow::Cow;
use std::time::Duration;

use protocol::{
    Close, Closed, CreateGroup, DemosReply, DemosRequest, ErrorReply, ExpertReply, ExpertRequest,
    GroupCreated, Info, PROTOCOL_VERSION, Pong, ProtocolError, Reset, Step, StepReply, Tensor, keys,
};
use serde::Serialize;
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;

use crate::episode::mix;
use crate::net::{Mode, ZenohArgs};

/// Why a call failed.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server answered with an error reply.
    #[error("server error {0}")]
    Server(#[from] ErrorReply),
    /// Zenoh failed, or the query timed out.
    #[error("transport: {0}")]
    Transport(String),
    /// Nobody serves the method's key (no server in this namespace).
    #[error("no server answered {0}")]
    NoServer(String),
    /// The reply did not decode.
    #[error(transparent)]
    Decode(#[from] ProtocolError),
    /// The server speaks another protocol version.
    #[error("server speaks protocol {server}, this client {client}")]
    Version {
        /// Server's.
        server: u32,
        /// Ours.
        client: u32,
    },
}

/// A reply payload, kept as received so tensors can be decoded without copying it.
pub struct Payload {
    bytes: ZBytes,
    owned: Option<Vec<u8>>,
}

impl Payload {
    fn new(bytes: ZBytes) -> Payload {
        let owned = match bytes.to_bytes() {
            Cow::Borrowed(_) => None,
            Cow::Owned(v) => Some(v),
        };
        Payload { bytes, owned }
    }

    /// The raw MessagePack bytes.
    pub fn bytes(&self) -> &[u8] {
        match (&self.owned, self.bytes.to_bytes()) {
            (Some(v), _) => v,
            (None, Cow::Borrowed(b)) => b,
            (None, Cow::Owned(_)) => unreachable!("contiguity checked in Payload::new"),
        }
    }

    /// Decodes the payload; tensors borrow from it.
    pub fn decode<'a, T: serde::Deserialize<'a>>(&'a self) -> Result<T, ProtocolError> {
        protocol::decode(self.bytes())
    }

    /// A `reset`/`step` reply.
    pub fn step_reply(&self) -> Result<StepReply<'_>, ProtocolError> {
        self.decode()
    }

    /// Size in bytes.
    pub fn len(&self) -> usize {
        self.bytes().len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// A connection to one server namespace. It declares a liveliness token, so the server frees
/// this client's groups as soon as the client goes away (even if it crashes).
pub struct Client {
    session: zenoh::Session,
    namespace: String,
    id: String,
    _token: LivelinessToken,
    /// Per-call timeout.
    pub timeout: Duration,
}

impl Client {
    /// Connects in client mode to the endpoints of `args` (e.g. `tcp/127.0.0.1:7447`).
    pub fn connect(args: &ZenohArgs, namespace: &str) -> Result<Client, ClientError> {
        let session = args.open(Mode::Client).map_err(ClientError::Transport)?;
        Client::with_session(session, namespace)
    }

    /// A client on an open session.
    pub fn with_session(session: zenoh::Session, namespace: &str) -> Result<Client, ClientError> {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let id = format!(
            "rs-{:016x}",
            mix(
                nanos,
                u64::from(std::process::id()) ^ (&session as *const _ as u64)
            )
        );
        let token = session
            .liveliness()
            .declare_token(keys::client_token(namespace, &id))
            .wait()
            .map_err(|e| ClientError::Transport(e.to_string()))?;
        Ok(Client {
            session,
            namespace: namespace.to_owned(),
            id,
            _token: token,
            timeout: Duration::from_secs(30),
        })
    }

    /// This client's id (owner of its groups).
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Sends raw bytes to a method and returns the raw reply.
    pub fn call_raw(&self, method: &str, payload: Vec<u8>) -> Result<Payload, ClientError> {
        let key = keys::method(&self.namespace, method);
        let replies = self
            .session
            .get(&key)
            .payload(payload)
            .timeout(self.timeout)
            .wait()
            .map_err(|e| ClientError::Transport(e.to_string()))?;
        let reply = replies.recv().map_err(|_| ClientError::NoServer(key.clone()))?;
        match reply.into_result() {
            Ok(sample) => Ok(Payload::new(sample.payload().clone())),
            Err(err) => {
                let bytes = err.payload().to_bytes();
                match protocol::decode::<ErrorReply>(&bytes) {
                    Ok(e) => Err(ClientError::Server(e)),
                    Err(_) => Err(ClientError::Transport(
                        String::from_utf8_lossy(&bytes).into_owned(),
                    )),
                }
            }
        }
    }

    /// Encodes `req` with this client's timeout as its `timeout_ms` (so the server drops the
    /// work once this call has given up), calls `method`.
    pub fn call<T: Serialize>(&self, method: &str, req: &T) -> Result<Payload, ClientError> {
        let timed = protocol::WithEnvelope {
            request: req,
            timeout_ms: Some(self.timeout.as_millis().min(u64::MAX as u128) as u64),
        };
        self.call_raw(method, protocol::encode(&timed))
    }

    /// The server's `info`, with a protocol version check.
    pub fn info(&self) -> Result<Info, ClientError> {
        let info: Info = self.call_raw("info", Vec::new())?.decode()?;
        if info.protocol_version != PROTOCOL_VERSION {
            return Err(ClientError::Version {
                server: info.protocol_version,
                client: PROTOCOL_VERSION,
            });
        }
        Ok(info)
    }

    /// An empty round trip.
    pub fn ping(&self) -> Result<Pong, ClientError> {
        Ok(self.call_raw("ping", Vec::new())?.decode()?)
    }

    /// Creates a group owned by this client (`client_id` is filled in).
    pub fn create(&self, req: &CreateGroup) -> Result<GroupCreated, ClientError> {
        let req = CreateGroup {
            client_id: self.id.clone(),
            ..req.clone()
        };
        Ok(self.call("create", &req)?.decode()?)
    }

    /// Resets a group.
    pub fn reset(&self, req: &Reset) -> Result<Payload, ClientError> {
        let p = self.call("reset", req)?;
        p.step_reply()?;
        Ok(p)
    }

    /// Steps a group with `[num_envs × 6]` actions.
    pub fn step(&self, group: u64, actions: &[f32]) -> Result<Payload, ClientError> {
        let rows = actions.len() / 6;
        let shape = if actions.len().is_multiple_of(6) {
            vec![rows, 6]
        } else {
            vec![actions.len()]
        };
        let req = Step {
            group,
            actions: Tensor::from_f32(&shape, actions),
        };
        self.call("step", &req)
    }

    /// The expert's actions for the group's current poses (`[num_envs × 6]`).
    pub fn expert(&self, group: u64) -> Result<Vec<f32>, ClientError> {
        let p = self.call("expert", &ExpertRequest { group })?;
        let r: ExpertReply<'_> = p.decode()?;
        Ok(r.actions.to_f32()?)
    }

    /// A page of demonstrations.
    pub fn demos(&self, req: &DemosRequest) -> Result<Payload, ClientError> {
        let p = self.call("demos", req)?;
        p.decode::<DemosReply<'_>>()?;
        Ok(p)
    }

    /// Closes a group.
    pub fn close(&self, group: u64) -> Result<(), ClientError> {
        let _: Closed = self.call("close", &Close { group })?.decode()?;
        Ok(())
    }
}
