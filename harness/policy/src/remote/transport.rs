//! Blocking transports to policy servers, used from the policy runtime's blocking threads.
//!
//! - [`Ws`]: openpi's and StarVLA's websocket protocol: the server speaks first with msgpack
//!   metadata; each request is one binary frame answered by one binary frame; a server error is a
//!   text frame (the traceback) followed by close code 1011.
//! - [`ZmqReq`]: GR00T's ZeroMQ REQ/REP.
//! - [`Http`]: OpenVLA's REST server (FastAPI on uvicorn): HTTP/1.1 POSTs on a keep-alive connection.
//!
//! Both wait for a server that is not up yet (retrying with backoff until the connect timeout) and
//! report each failure as a [`CallError`] that says whether a retry on a fresh connection can help.

use std::io::{Read, Write};
use std::net::{TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use tungstenite::client::IntoClientRequest;
use tungstenite::protocol::WebSocketConfig;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

#[derive(Debug, thiserror::Error)]
pub enum CallError {
    /// The server answered with an error; the request itself failed (not retried).
    #[error("the policy server reported an error: {0}")]
    Server(String),
    /// No answer within the request timeout (not retried: the server may still be computing).
    #[error("the policy server did not answer within {0:.1?}")]
    Timeout(Duration),
    /// The connection broke (server restarted, network); a fresh connection may succeed.
    #[error("connection to the policy server lost: {0}")]
    Connection(String),
    /// Could not connect at all within the connect timeout.
    #[error("cannot reach the policy server at {addr} within {waited:.1?}: {last}")]
    Unreachable { addr: String, waited: Duration, last: String },
}

impl CallError {
    pub fn retryable(&self) -> bool {
        matches!(self, CallError::Connection(_))
    }
}

#[derive(Debug, Clone)]
pub struct Timeouts {
    pub connect: Duration,
    pub request: Duration,
}

/// Retries `attempt` with exponential backoff (0.1 s doubling to 2 s) until it succeeds or `limit`
/// has passed; says on stderr every few seconds what it is waiting for (a server that is not up
/// yet would otherwise leave the screen silent for the whole --connect-timeout).
fn with_backoff<T>(addr: &str, limit: Duration, mut attempt: impl FnMut() -> Result<T, String>) -> Result<T, CallError> {
    const SAY_EVERY: Duration = Duration::from_secs(5);
    let start = Instant::now();
    let mut delay = Duration::from_millis(100);
    let mut next_word = SAY_EVERY;
    loop {
        match attempt() {
            Ok(v) => return Ok(v),
            Err(last) => {
                if start.elapsed() >= next_word {
                    eprintln!(
                        "waiting for the policy server at {addr} ({:.0} s of {:.0}, --connect-timeout): {last}",
                        start.elapsed().as_secs_f64(),
                        limit.as_secs_f64()
                    );
                    next_word += SAY_EVERY;
                }
                // Waits out the whole limit (`--connect-timeout`): the last sleep is cut to what is
                // left, and one more attempt follows it.
                let left = limit.saturating_sub(start.elapsed());
                if left.is_zero() {
                    return Err(CallError::Unreachable { addr: addr.to_string(), waited: start.elapsed(), last });
                }
                std::thread::sleep(delay.min(left));
                delay = (delay * 2).min(Duration::from_secs(2));
            }
        }
    }
}

/// A TCP stream whose reads and writes all end by one deadline, however the peer paces its bytes:
/// a websocket server that sends pings (which `read` answers and reads past), a reply in many
/// fragments or byte by byte, cannot stretch a request past its timeout. Each read or write gets
/// what is left of the deadline as its socket timeout, and none starts after it.
pub struct DeadlineStream {
    tcp: TcpStream,
    deadline: Instant,
}

impl DeadlineStream {
    fn new(tcp: TcpStream, timeout: Duration) -> Self {
        DeadlineStream { tcp, deadline: Instant::now() + timeout }
    }

    /// Starts a request: everything until the next call must be done within `timeout`.
    pub fn set_deadline(&mut self, timeout: Duration) {
        self.deadline = Instant::now() + timeout;
    }

    fn left(&self) -> std::io::Result<Duration> {
        let left = self.deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(std::io::Error::new(std::io::ErrorKind::TimedOut, "the request's deadline has passed"));
        }
        Ok(left)
    }
}

impl Read for DeadlineStream {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        self.tcp.set_read_timeout(Some(self.left()?))?;
        self.tcp.read(buf)
    }
}

impl Write for DeadlineStream {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.tcp.set_write_timeout(Some(self.left()?))?;
        self.tcp.write(buf)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.tcp.flush()
    }
}

/// A websocket on a [`DeadlineStream`], in TLS for `wss://` (the same deadline bounds the TLS
/// records' reads and writes): set its deadline before each request.
pub type Socket = WebSocket<MaybeTlsStream<DeadlineStream>>;

/// Starts a request on `socket`: its send and every read up to its reply end within `timeout`.
pub fn start_request(socket: &mut Socket, timeout: Duration) {
    match socket.get_mut() {
        MaybeTlsStream::Plain(s) => s.set_deadline(timeout),
        MaybeTlsStream::Rustls(tls) => tls.sock.set_deadline(timeout),
        _ => unreachable!("only the plain and rustls streams are built"),
    }
}

/// `HOST:PORT` of a `ws://` or `wss://` URL (`parse_spec` requires the port).
fn host_port(url: &str) -> &str {
    url.split_once("://").map_or(url, |(_, rest)| rest).split('/').next().unwrap_or_default()
}

/// The TLS client settings of `wss://`: the system's trusted roots (and `SSL_CERT_FILE`'s, which
/// rustls-native-certs reads), with the aws-lc-rs provider named here (the build links more than
/// one, so none is chosen by default). Read once per process: every handshake, retry and
/// reconnection of every worker shares them.
fn tls_connector() -> Result<tungstenite::Connector, String> {
    static CONFIG: std::sync::OnceLock<Result<std::sync::Arc<rustls::ClientConfig>, String>> = std::sync::OnceLock::new();
    let config = CONFIG.get_or_init(|| {
        let mut roots = rustls::RootCertStore::empty();
        let found = rustls_native_certs::load_native_certs();
        for cert in found.certs {
            let _ = roots.add(cert);
        }
        if roots.is_empty() {
            return Err(format!("no trusted TLS root certificates found ({:?}); set SSL_CERT_FILE", found.errors));
        }
        let config = rustls::ClientConfig::builder_with_provider(std::sync::Arc::new(rustls::crypto::aws_lc_rs::default_provider()))
            .with_safe_default_protocol_versions()
            .map_err(|e| e.to_string())?
            .with_root_certificates(roots)
            .with_no_client_auth();
        Ok(std::sync::Arc::new(config))
    });
    config.clone().map(tungstenite::Connector::Rustls)
}

pub struct Ws {
    socket: Socket,
    /// The server's metadata frame, decoded.
    pub metadata: rmpv::Value,
}

/// A websocket handshake with `url`, retried with backoff up to the connect timeout; nothing is read
/// after it (vla-eval's protocol: the client speaks first).
pub fn open_websocket(url: &str, api_key: Option<&str>, t: &Timeouts) -> Result<Socket, CallError> {
    with_backoff(url, t.connect, || handshake(url, api_key, t))
}

/// A TCP connection to `HOST:PORT` (2 s to connect), Nagle off: requests are single messages.
fn tcp_connect(hostport: &str) -> Result<TcpStream, String> {
    let addr = hostport
        .to_socket_addrs()
        .map_err(|e| format!("cannot resolve {hostport}: {e}"))?
        .next()
        .ok_or_else(|| format!("{hostport} resolves to no address"))?;
    let stream = TcpStream::connect_timeout(&addr, Duration::from_secs(2)).map_err(|e| e.to_string())?;
    stream.set_nodelay(true).map_err(|e| e.to_string())?;
    Ok(stream)
}

/// The handshake (and, for openpi's protocol, the metadata frame after it) must be done within one
/// request timeout.
fn handshake(url: &str, api_key: Option<&str>, t: &Timeouts) -> Result<Socket, String> {
    let tcp = tcp_connect(host_port(url))?;
    let stream = DeadlineStream::new(tcp, t.request);
    let connector = if url.starts_with("wss://") { tls_connector()? } else { tungstenite::Connector::Plain };
    let mut request = url.into_client_request().map_err(|e| e.to_string())?;
    if let Some(key) = api_key {
        let value = format!("Api-Key {key}").parse().map_err(|_| "the API key is not a valid header value".to_string())?;
        request.headers_mut().insert("Authorization", value);
    }
    let config = WebSocketConfig::default().max_message_size(Some(256 << 20)).max_frame_size(Some(256 << 20));
    let (socket, _) = tungstenite::client_tls_with_config(request, stream, Some(config), Some(connector))
        .map_err(|e| format!("websocket handshake: {e}"))?;
    Ok(socket)
}

impl Ws {
    pub fn connect(url: &str, api_key: Option<&str>, t: &Timeouts) -> Result<Ws, CallError> {
        with_backoff(url, t.connect, || {
            let mut socket = handshake(url, api_key, t)?;
            let first = socket.read().map_err(|e| format!("waiting for the metadata frame: {e}"))?;
            let metadata = match first {
                Message::Binary(b) => super::codec::decode(&b).map_err(|e| format!("metadata frame: {e:#}"))?,
                other => return Err(format!("expected a binary metadata frame, got {}", kind(&other))),
            };
            Ok(Ws { socket, metadata })
        })
    }

    pub fn call(&mut self, payload: Vec<u8>, timeout: Duration) -> Result<Vec<u8>, CallError> {
        start_request(&mut self.socket, timeout);
        self.socket.send(Message::Binary(payload.into())).map_err(|e| io_error(e, timeout))?;
        loop {
            match self.socket.read().map_err(|e| io_error(e, timeout))? {
                Message::Binary(b) => return Ok(b.to_vec()),
                Message::Text(t) => return Err(CallError::Server(t.to_string())),
                Message::Close(frame) => {
                    let why = frame.map(|f| format!("code {}: {}", u16::from(f.code), f.reason)).unwrap_or_else(|| "no reason".into());
                    return Err(CallError::Connection(format!("server closed the connection ({why})")));
                }
                Message::Ping(_) | Message::Pong(_) | Message::Frame(_) => continue,
            }
        }
    }
}

fn kind(m: &Message) -> &'static str {
    match m {
        Message::Text(_) => "a text frame",
        Message::Binary(_) => "a binary frame",
        Message::Close(_) => "a close frame",
        _ => "a control frame",
    }
}

pub(super) fn io_error(e: tungstenite::Error, timeout: Duration) -> CallError {
    match &e {
        tungstenite::Error::Io(io) if matches!(io.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {
            CallError::Timeout(timeout)
        }
        _ => CallError::Connection(e.to_string()),
    }
}

/// GR00T's REQ socket. The zeromq crate is async; the blocking policy thread drives it on the
/// runtime it was spawned from. A REQ socket that missed a reply is unusable, so every failure
/// drops it and the next call connects afresh.
pub struct ZmqReq {
    socket: zeromq::ReqSocket,
    handle: tokio::runtime::Handle,
}

impl ZmqReq {
    pub fn connect(endpoint: &str, t: &Timeouts) -> Result<ZmqReq, CallError> {
        use zeromq::Socket;
        let handle =
            tokio::runtime::Handle::try_current().map_err(|_| CallError::Connection("the GR00T client needs the tokio runtime".into()))?;
        with_backoff(endpoint, t.connect, || {
            handle.block_on(async {
                // A server's frame header is not trusted further than the websocket one is.
                let mut options = zeromq::SocketOptions::default();
                options.max_frame_size(Some(256 << 20));
                let mut socket = zeromq::ReqSocket::with_options(options);
                match tokio::time::timeout(Duration::from_secs(2), socket.connect(endpoint)).await {
                    Ok(Ok(())) => Ok(ZmqReq { socket, handle: handle.clone() }),
                    Ok(Err(e)) => Err(e.to_string()),
                    Err(_) => Err("connect timed out".into()),
                }
            })
        })
    }

    pub fn call(&mut self, payload: Vec<u8>, timeout: Duration) -> Result<Vec<u8>, CallError> {
        use zeromq::{SocketRecv, SocketSend};
        let socket = &mut self.socket;
        self.handle.block_on(async {
            tokio::time::timeout(timeout, socket.send(zeromq::ZmqMessage::from(payload)))
                .await
                .map_err(|_| CallError::Timeout(timeout))?
                .map_err(|e| CallError::Connection(e.to_string()))?;
            let reply = tokio::time::timeout(timeout, socket.recv())
                .await
                .map_err(|_| CallError::Timeout(timeout))?
                .map_err(|e| CallError::Connection(e.to_string()))?;
            let frames = reply.into_vec();
            if frames.len() != 1 {
                return Err(CallError::Connection(format!("expected one reply frame, got {}", frames.len())));
            }
            Ok(frames[0].to_vec())
        })
    }
}

/// One HTTP/1.1 keep-alive connection to a REST policy server. uvicorn closes a connection that
/// has been idle for 5 s (its `timeout_keep_alive`); a request that meets such a closed connection
/// fails as [`CallError::Connection`], so the caller opens a fresh one and sends it again.
pub struct Http {
    stream: TcpStream,
    /// `HOST:PORT`, the Host header.
    host: String,
    /// Set when the server said `Connection: close`: the next call needs a fresh connection.
    closed: bool,
}

/// A server's answer: the status code and the body.
pub struct HttpReply {
    pub status: u16,
    pub body: Vec<u8>,
}

/// The largest reply accepted (an action chunk is a few kB; this only stops a runaway server).
const MAX_HTTP_REPLY: usize = 64 << 20;

impl Http {
    pub fn connect(url: &str, t: &Timeouts) -> Result<Http, CallError> {
        let host = url.trim_start_matches("http://").split('/').next().unwrap_or_default().to_string();
        with_backoff(url, t.connect, || Ok(Http { stream: tcp_connect(&host)?, host: host.clone(), closed: false }))
    }

    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// POSTs `body` as JSON to `path` and reads the whole reply within `timeout`.
    pub fn post_json(&mut self, path: &str, body: &[u8], timeout: Duration) -> Result<HttpReply, CallError> {
        use std::io::Write;
        let io = |e: std::io::Error| match e.kind() {
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => CallError::Timeout(timeout),
            _ => CallError::Connection(e.to_string()),
        };
        // (Reads set their own timeout: what is left of `timeout`.)
        self.stream.set_write_timeout(Some(timeout)).map_err(io)?;
        let head = format!(
            "POST {path} HTTP/1.1\r\nHost: {}\r\nContent-Type: application/json\r\nAccept: application/json\r\nContent-Length: {}\r\n\r\n",
            self.host,
            body.len()
        );
        // One write: a head sent apart from its body meets the server's delayed ACK (+40 ms).
        let mut request = Vec::with_capacity(head.len() + body.len());
        request.extend_from_slice(head.as_bytes());
        request.extend_from_slice(body);
        self.stream.write_all(&request).map_err(io)?;
        let deadline = Instant::now() + timeout;
        let mut buf = Vec::with_capacity(8192);
        let (status, header_len, length, chunked, close) = loop {
            self.fill(&mut buf, deadline, timeout)?;
            let mut headers = [httparse::EMPTY_HEADER; 32];
            let mut response = httparse::Response::new(&mut headers);
            match response.parse(&buf) {
                Ok(httparse::Status::Complete(n)) => {
                    let header = |name: &str| {
                        response
                            .headers
                            .iter()
                            .find(|h| h.name.eq_ignore_ascii_case(name))
                            .map(|h| String::from_utf8_lossy(h.value).trim().to_ascii_lowercase())
                    };
                    let length = match header("content-length") {
                        Some(v) => Some(v.parse::<usize>().map_err(|_| CallError::Connection(format!("bad Content-Length {v:?}")))?),
                        None => None,
                    };
                    let chunked = header("transfer-encoding").is_some_and(|v| v.contains("chunked"));
                    let close = header("connection").is_some_and(|v| v == "close");
                    break (response.code.unwrap_or(0), n, length, chunked, close);
                }
                Ok(httparse::Status::Partial) => continue,
                Err(e) => return Err(CallError::Connection(format!("unreadable HTTP reply: {e}"))),
            }
        };
        buf.drain(..header_len);
        let body = if chunked {
            self.read_chunked(buf, deadline, timeout)?
        } else if let Some(n) = length {
            if n > MAX_HTTP_REPLY {
                return Err(CallError::Connection(format!("the reply announces {n} bytes")));
            }
            while buf.len() < n {
                self.fill(&mut buf, deadline, timeout)?;
            }
            buf.truncate(n);
            buf
        } else {
            // No length: the body ends when the server closes the connection.
            self.closed = true;
            loop {
                match self.fill(&mut buf, deadline, timeout) {
                    Ok(()) => continue,
                    Err(CallError::Connection(_)) => break buf,
                    Err(e) => return Err(e),
                }
            }
        };
        self.closed |= close;
        Ok(HttpReply { status, body })
    }

    /// Reads more bytes into `buf`; the end of the stream is a lost connection.
    fn fill(&mut self, buf: &mut Vec<u8>, deadline: Instant, timeout: Duration) -> Result<(), CallError> {
        use std::io::Read;
        let left = deadline.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(CallError::Timeout(timeout));
        }
        self.stream.set_read_timeout(Some(left)).map_err(|e| CallError::Connection(e.to_string()))?;
        let mut chunk = [0u8; 65536];
        match self.stream.read(&mut chunk) {
            Ok(0) => Err(CallError::Connection("the server closed the connection".into())),
            Ok(n) if buf.len() + n > MAX_HTTP_REPLY => Err(CallError::Connection(format!("the reply exceeds {MAX_HTTP_REPLY} bytes"))),
            Ok(n) => {
                buf.extend_from_slice(&chunk[..n]);
                Ok(())
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => Err(CallError::Timeout(timeout)),
            Err(e) => Err(CallError::Connection(e.to_string())),
        }
    }

    /// A `Transfer-Encoding: chunked` body: hex size line, data, CRLF, ..., a zero-size chunk.
    fn read_chunked(&mut self, mut buf: Vec<u8>, deadline: Instant, timeout: Duration) -> Result<Vec<u8>, CallError> {
        let mut body = Vec::new();
        loop {
            let line_end = loop {
                if let Some(i) = buf.windows(2).position(|w| w == b"\r\n") {
                    break i;
                }
                self.fill(&mut buf, deadline, timeout)?;
            };
            let line = String::from_utf8_lossy(&buf[..line_end]).to_string();
            let size = usize::from_str_radix(line.split(';').next().unwrap_or("").trim(), 16)
                .map_err(|_| CallError::Connection(format!("bad chunk size line {line:?}")))?;
            // Checked before any sum with `size`, which the server chose: a size near usize::MAX
            // would wrap the sums below (and panic the client's thread on the slice).
            if size > MAX_HTTP_REPLY - body.len() {
                return Err(CallError::Connection(format!("the reply exceeds {MAX_HTTP_REPLY} bytes (a chunk of {size})")));
            }
            while buf.len() < line_end + 2 + size + 2 {
                self.fill(&mut buf, deadline, timeout)?;
            }
            body.extend_from_slice(&buf[line_end + 2..line_end + 2 + size]);
            buf.drain(..line_end + 2 + size + 2);
            if size == 0 {
                // Trailers, if any, are not read: the connection is not reused after them.
                if !buf.is_empty() {
                    self.closed = true;
                }
                return Ok(body);
            }
        }
    }
}

/// The start of a reply body, for an error message.
pub fn snippet(body: &[u8]) -> String {
    let s = String::from_utf8_lossy(&body[..body.len().min(300)]).to_string();
    if body.len() > 300 {
        format!("{s}...")
    } else {
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_waits_the_whole_limit_and_no_longer() {
        let mut tries = 0;
        let start = Instant::now();
        let r: Result<(), CallError> = with_backoff("x", Duration::from_millis(1700), || {
            tries += 1;
            Err("refused".into())
        });
        let waited = start.elapsed();
        assert!(matches!(r, Err(CallError::Unreachable { .. })));
        assert!(waited >= Duration::from_millis(1700) && waited < Duration::from_millis(2000), "{waited:?}");
        assert!(tries >= 6, "{tries}");
    }

    /// A websocket server on a free port that sends a metadata frame, answers its first request, and
    /// then keeps every later one busy with `stall` for 5 s without answering.
    fn stalling_server(stall: fn(&mut WebSocket<TcpStream>)) -> String {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("ws://{}", listener.local_addr().unwrap());
        std::thread::spawn(move || {
            let (tcp, _) = listener.accept().unwrap();
            let mut ws = tungstenite::accept(tcp).unwrap();
            let meta = super::super::codec::encode(&rmpv::Value::Map(vec![]));
            ws.send(Message::Binary(meta.into())).unwrap();
            let _ = ws.read();
            ws.send(Message::Binary(vec![0xc0].into())).unwrap();
            let _ = ws.read();
            stall(&mut ws);
        });
        url
    }

    fn second_request_times_out(stall: fn(&mut WebSocket<TcpStream>)) {
        let t = Timeouts { connect: Duration::from_secs(5), request: Duration::from_millis(600) };
        let mut ws = Ws::connect(&stalling_server(stall), None, &t).unwrap();
        assert_eq!(ws.call(vec![1], t.request).unwrap(), vec![0xc0]);
        let start = Instant::now();
        let r = ws.call(vec![2], t.request);
        assert!(matches!(r, Err(CallError::Timeout(_))), "{r:?}");
        // Ends at the request's deadline, not after the 5 s the server keeps sending.
        assert!(start.elapsed() < Duration::from_millis(1500), "{:?}", start.elapsed());
    }

    /// An HTTP server on a free port that answers one request with `reply`, then closes.
    fn http_server(reply: &'static [u8]) -> String {
        use std::io::Read;
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        std::thread::spawn(move || {
            let (mut tcp, _) = listener.accept().unwrap();
            let mut buf = [0u8; 65536];
            let _ = tcp.read(&mut buf);
            let _ = tcp.write_all(reply);
        });
        url
    }

    #[test]
    fn a_chunk_size_that_would_wrap_is_a_connection_error_not_a_panic() {
        let t = Timeouts { connect: Duration::from_secs(5), request: Duration::from_secs(5) };
        for reply in [
            &b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\nffffffffffffffff\r\nx\r\n"[..],
            &b"HTTP/1.1 200 OK\r\nTransfer-Encoding: chunked\r\n\r\n2\r\nab\r\nfffffffffffffffe\r\nx\r\n"[..],
        ] {
            let mut http = Http::connect(&http_server(reply), &t).unwrap();
            let r = http.post_json("/act", b"{}", t.request);
            assert!(matches!(&r, Err(CallError::Connection(m)) if m.contains("exceeds")), "{:?}", r.map(|r| r.status));
        }
    }

    #[test]
    fn pings_do_not_extend_a_request_past_its_timeout() {
        second_request_times_out(|ws| {
            for _ in 0..50 {
                if ws.send(Message::Ping(vec![1].into())).is_err() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        });
    }

    #[test]
    fn a_reply_in_slow_fragments_does_not_extend_a_request_past_its_timeout() {
        use tungstenite::protocol::frame::coding::{Data, OpCode};
        use tungstenite::protocol::frame::Frame;
        second_request_times_out(|ws| {
            for i in 0..50 {
                let op = if i == 0 { OpCode::Data(Data::Binary) } else { OpCode::Data(Data::Continue) };
                if ws.send(Message::Frame(Frame::message(vec![0u8; 4], op, false))).is_err() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
        });
    }
}
