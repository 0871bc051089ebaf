//! A blocking client of a running daemon's local API (`docs/local-api.md`).

use std::fmt;
use std::io::{self, Write};
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::{Map, Value};

use crate::api::{
    ErrorReply, Event, Peer, PeerList, Publish, Published, Request, Status, Subscribe, Subscribed,
};
use crate::frame::{self, Frame, FrameError};

/// How long a request waits for its reply.
pub const REPLY_TIMEOUT: Duration = Duration::from_secs(10);

/// Why a local API call failed.
#[derive(Debug)]
pub enum ClientError {
    /// The socket could not be connected.
    Connect {
        /// The socket's path.
        path: PathBuf,
        /// Why.
        source: io::Error,
    },
    /// Sending failed.
    Send(io::Error),
    /// A frame could not be read.
    Frame(FrameError),
    /// The daemon closed the connection before replying.
    Closed,
    /// The daemon refused the request (`"ok": false`); its error text.
    Refused(String),
    /// A reply or event that is not the documented message.
    Decode(serde_json::Error),
}

impl fmt::Display for ClientError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ClientError::Connect { path, source } => write!(
                f,
                "{}: {source} (is covisd running? --socket PATH)",
                path.display()
            ),
            ClientError::Send(e) => write!(f, "local API: {e}"),
            ClientError::Frame(e) => write!(f, "local API: {e}"),
            ClientError::Closed => f.write_str("local API: the daemon closed the connection"),
            ClientError::Refused(e) => write!(f, "covisd: {e}"),
            ClientError::Decode(e) => write!(f, "local API: unexpected message: {e}"),
        }
    }
}

impl std::error::Error for ClientError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            ClientError::Connect { source, .. } => Some(source),
            ClientError::Send(e) => Some(e),
            ClientError::Frame(e) => Some(e),
            ClientError::Decode(e) => Some(e),
            ClientError::Closed | ClientError::Refused(_) => None,
        }
    }
}

/// A connection to a running daemon's local API.
pub struct Client {
    stream: UnixStream,
}

impl Client {
    /// Connects to the socket at `path`.
    pub fn connect(path: &Path) -> Result<Client, ClientError> {
        let stream = UnixStream::connect(path).map_err(|source| ClientError::Connect {
            path: path.to_owned(),
            source,
        })?;
        Ok(Client { stream })
    }

    /// Sends one frame.
    pub fn send<H: Serialize + ?Sized>(
        &mut self,
        header: &H,
        payload: &[u8],
    ) -> Result<(), ClientError> {
        self.stream
            .write_all(&frame::encode(header, payload))
            .map_err(ClientError::Send)
    }

    /// Reads one frame (`None` at the end of the stream).
    pub fn read(&mut self) -> Result<Option<Frame>, ClientError> {
        frame::read_blocking(&mut self.stream).map_err(ClientError::Frame)
    }

    /// Reads one event and its payload (`None` at the end of the stream).
    pub fn next_event(&mut self) -> Result<Option<(Event, Vec<u8>)>, ClientError> {
        match self.read()? {
            None => Ok(None),
            Some(f) => {
                let event = f.decode().map_err(ClientError::Decode)?;
                Ok(Some((event, f.payload)))
            }
        }
    }

    /// Sends a request and returns the successful reply's header as it came: for callers
    /// that show or check the JSON itself (`covisd status --json`, wire tests).
    pub fn request<H: Serialize + ?Sized>(
        &mut self,
        header: &H,
        payload: &[u8],
    ) -> Result<Map<String, Value>, ClientError> {
        self.stream
            .set_read_timeout(Some(REPLY_TIMEOUT))
            .map_err(ClientError::Send)?;
        self.send(header, payload)?;
        let f = self.read()?.ok_or(ClientError::Closed)?;
        if f.header.get("ok") != Some(&Value::Bool(true)) {
            let text = f
                .decode::<ErrorReply>()
                .map(|e| e.error)
                .unwrap_or_else(|_| "request failed".into());
            return Err(ClientError::Refused(text));
        }
        Ok(f.header)
    }

    fn call<T: DeserializeOwned>(
        &mut self,
        request: &Request,
        payload: &[u8],
    ) -> Result<T, ClientError> {
        let header = self.request(request, payload)?;
        T::deserialize(&Value::Object(header)).map_err(ClientError::Decode)
    }

    /// The daemon's status.
    pub fn status(&mut self) -> Result<Status, ClientError> {
        self.call(&Request::Status, &[])
    }

    /// The daemon's peer table.
    pub fn peers(&mut self) -> Result<Vec<Peer>, ClientError> {
        self.call::<PeerList>(&Request::Peers, &[]).map(|p| p.peers)
    }

    /// Publishes an embedding; returns the capture time used.
    pub fn publish(&mut self, fields: Publish, tensor: &[u8]) -> Result<u64, ClientError> {
        self.call::<Published>(&Request::Publish(fields), tensor)
            .map(|p| p.capture_time_us)
    }

    /// Subscribes to the events named (`None`: all) and clears the read timeout a request
    /// sets: events may be seconds apart. Read them with [`Client::next_event`] (or
    /// [`Client::read`]). Returns the names subscribed to.
    pub fn subscribe(&mut self, events: Option<Vec<String>>) -> Result<Vec<String>, ClientError> {
        let reply: Subscribed = self.call(&Request::Subscribe(Subscribe { events }), &[])?;
        self.stream
            .set_read_timeout(None)
            .map_err(ClientError::Send)?;
        Ok(reply.events)
    }
}
