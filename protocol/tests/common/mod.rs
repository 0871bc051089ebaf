//! Helpers shared by the protocol's integration tests.
#![allow(dead_code)] // Each test binary uses a different subset.

pub mod team;

use covis_protocol::{
    Auth, Dtype, Embedding, Endpoint, EndpointConfig, Event, Identity, Instant, ModelId, NodeId,
    Quantization, ReceivedEmbedding, SchedulerKind, SwarmKey,
};

pub fn key(byte: u8) -> Auth {
    Auth::SwarmKey(SwarmKey::from_bytes([byte; 32]))
}

pub fn endpoint_with(node: u32, epoch: u64, auth: Auth, config: EndpointConfig) -> Endpoint {
    let identity = Identity {
        node_id: NodeId(node),
        boot_epoch: epoch,
        auth,
    };
    Endpoint::new(config, identity, u64::from(node), Instant::ZERO).expect("valid config")
}

/// The default configuration with the naive scheduler, which sends at once, and no parity:
/// for tests of the codec, reassembly and endpoint that test neither scheduling nor parity.
pub fn naive() -> EndpointConfig {
    EndpointConfig {
        scheduler: SchedulerKind::Naive,
        parity_fragments: 0,
        ..EndpointConfig::default()
    }
}

pub fn endpoint(node: u32, epoch: u64) -> Endpoint {
    endpoint_with(node, epoch, key(7), naive())
}

pub fn at(ms: u64) -> Instant {
    Instant::from_micros(ms * 1000)
}

/// Every datagram the endpoint has to send now.
pub fn transmit_all(ep: &mut Endpoint, now: Instant) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    let mut buf = vec![0u8; ep.config().max_datagram_payload];
    while let Some(len) = ep.poll_transmit(now, &mut buf) {
        out.push(buf[..len].to_vec());
    }
    out
}

/// Publishes `e` and returns its datagrams.
pub fn datagrams_of(ep: &mut Endpoint, now: Instant, e: Embedding) -> Vec<Vec<u8>> {
    ep.publish(now, e).expect("publish accepts it");
    transmit_all(ep, now)
}

pub fn deliver(ep: &mut Endpoint, now: Instant, datagrams: &[Vec<u8>]) {
    for d in datagrams {
        ep.handle_datagram(now, d);
    }
}

pub fn events(ep: &mut Endpoint) -> Vec<Event> {
    std::iter::from_fn(|| ep.poll_event()).collect()
}

pub fn received(ep: &mut Endpoint) -> Vec<ReceivedEmbedding> {
    events(ep)
        .into_iter()
        .filter_map(|e| match e {
            Event::EmbeddingReceived(r) => Some(r),
            _ => None,
        })
        .collect()
}

/// A 128 x 24 f16 embedding (the deployed CoViS-Net shape) whose bytes depend on `seed`,
/// captured at `seed` x 66 666 us.
pub fn covis_embedding(seed: u64) -> Embedding {
    covis_embedding_at(seed, seed * 66_666)
}

/// [`covis_embedding`] captured at network time `capture_us`.
pub fn covis_embedding_at(seed: u64, capture_us: u64) -> Embedding {
    let tensor = (0..128 * 24 * 2)
        .map(|i| {
            let b = (i as u64).wrapping_mul(31).wrapping_add(seed * 17) as u8;
            // A clear top exponent bit in each value's high byte: every f16 finite.
            if i % 2 == 1 {
                b & 0xbf
            } else {
                b
            }
        })
        .collect();
    Embedding::new(
        (seed % 3) as u16,
        capture_us,
        ModelId::new("oyu1brtpe18").unwrap(),
        Dtype::F16,
        128,
        24,
        Vec::new(),
        tensor,
    )
    .unwrap()
}

pub fn u8_embedding(rows: u16, features: u16) -> Embedding {
    let q = (0..features)
        .map(|f| Quantization {
            scale: 0.01 * f32::from(f + 1),
            offset: -0.5,
        })
        .collect();
    let n = usize::from(rows) * usize::from(features);
    Embedding::new(
        9,
        1,
        ModelId::new("u8model").unwrap(),
        Dtype::U8,
        rows,
        features,
        q,
        (0..n).map(|i| i as u8).collect(),
    )
    .unwrap()
}

/// The header and plaintext body of `datagram`, sealed under `key(key_byte)`.
pub fn opened(datagram: &[u8], key_byte: u8) -> (covis_protocol::wire::Header, Vec<u8>) {
    use chacha20poly1305::{AeadInOut, KeyInit, Tag, XChaCha20Poly1305};
    use covis_protocol::wire::{Header, HEADER_LEN, TAG_LEN};
    let header = Header::parse(datagram).expect("a valid header");
    let cipher = XChaCha20Poly1305::new(&[key_byte; 32].into());
    let mut nonce = [0u8; 24];
    nonce[..20].copy_from_slice(&datagram[8..28]);
    let (covered, tag) = datagram.split_at(datagram.len() - TAG_LEN);
    let mut body = covered[HEADER_LEN..].to_vec();
    let tag = Tag::try_from(tag).expect("a 16-byte tag");
    cipher
        .decrypt_inout_detached(
            &nonce.into(),
            &covered[..HEADER_LEN],
            body.as_mut_slice().into(),
            &tag,
        )
        .expect("sealed under that key");
    (header, body)
}

fn sealed(key_byte: u8, header: &covis_protocol::wire::Header, body: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; covis_protocol::wire::HEADER_LEN + body.len() + 16];
    let len = covis_protocol::auth::write_datagram(&key(key_byte), header, body, &mut out)
        .expect("room for the datagram");
    out.truncate(len);
    out
}

/// `datagram`, sealed under `key(key_byte)`, with its plaintext body changed by `change` and
/// sealed again under the same header: what a sender with a faulty encoder would send.
pub fn resealed(datagram: &[u8], key_byte: u8, change: impl Fn(&mut [u8])) -> Vec<u8> {
    let (header, mut body) = opened(datagram, key_byte);
    change(&mut body);
    sealed(key_byte, &header, &body)
}

/// `datagram`, sealed under `key(key_byte)`, with its header changed by `change` and sealed
/// again with the same body: what a sender with faulty header fields would send.
pub fn reheadered(
    datagram: &[u8],
    key_byte: u8,
    change: impl Fn(&mut covis_protocol::wire::Header),
) -> Vec<u8> {
    let (mut header, body) = opened(datagram, key_byte);
    change(&mut header);
    sealed(key_byte, &header, &body)
}

/// `datagram`, sealed under `key(key_byte)`, with its header changed by `header_change` and
/// its plaintext body by `change`, sealed again: what a key holder can forge.
pub fn forged(
    datagram: &[u8],
    key_byte: u8,
    header_change: impl Fn(&mut covis_protocol::wire::Header),
    change: impl Fn(&mut [u8]),
) -> Vec<u8> {
    let (mut header, mut body) = opened(datagram, key_byte);
    header_change(&mut header);
    change(&mut body);
    sealed(key_byte, &header, &body)
}
