//! The test vectors in `docs/protocol.md` are what this code writes and reads.
//!
//! The vectors are rendered here from their inputs and must appear verbatim between the
//! `<!-- vectors:begin -->` and `<!-- vectors:end -->` markers of the document (code to
//! text); then the bytes are read back from the document and must be what the code sends,
//! be accepted and deliver the embedding (text to code). Vector 4 is what an endpoint at the
//! defaults sends; vectors 4 and 5 carry parity that the crate's other rate would not give.

mod common;

use common::*;
use covis_protocol::auth::write_datagram;
use covis_protocol::wire::{Header, Kind, ReceptionReport, ScheduleBlock, HEADER_LEN};
use covis_protocol::{
    message, Auth, Dtype, Embedding, EndpointConfig, Event, Instant, ModelId, Quantization,
    SwarmKey,
};
use reed_solomon_simd::engine::DefaultEngine;
use reed_solomon_simd::rate::{HighRateEncoder, LowRateEncoder, RateEncoder};
use sha2::{Digest, Sha256};

fn hex(bytes: &[u8]) -> String {
    bytes
        .chunks(32)
        .map(|c| c.iter().map(|b| format!("{b:02x}")).collect::<String>())
        .collect::<Vec<_>>()
        .join("\n           ")
}

fn vector_key() -> SwarmKey {
    SwarmKey::from_bytes(core::array::from_fn(|i| i as u8))
}

fn vector_embedding() -> Embedding {
    Embedding::new(
        1,
        1_000_000,
        ModelId::new("test").unwrap(),
        Dtype::U8,
        2,
        2,
        vec![
            Quantization {
                scale: 1.0,
                offset: 0.0,
            },
            Quantization {
                scale: 0.5,
                offset: -1.0,
            },
        ],
        vec![1, 2, 3, 4],
    )
    .unwrap()
}

fn vector_schedule() -> ScheduleBlock {
    ScheduleBlock {
        network_time_us: 1_000_500,
        slot: 3,
        cycle_in_use: 8,
        cycle_slots: 8,
        rate_centihertz: 1500,
        flags: 0,
        reports: vec![ReceptionReport {
            node_id: 7,
            heard: 250,
            flags: 0,
            slot: 5,
            cycle_slots: 8,
        }],
    }
}

fn vector_header(sealed: bool, has_schedule: bool) -> Header {
    Header {
        kind: Kind::EmbeddingFragment,
        sealed,
        has_schedule,
        fragment_index: 0,
        data_fragments: 1,
        total_fragments: 1,
        node_id: 42,
        boot_epoch: 0x0123_4567_89ab_cdef,
        counter: 7,
        sequence: 3,
    }
}

/// (plaintext body, datagram) for one vector.
fn build(auth: &Auth, header: &Header, schedule: Option<&ScheduleBlock>) -> (Vec<u8>, Vec<u8>) {
    let mut body = vec![0u8; 128];
    let mut len = schedule.map_or(0, |s| s.emit(&mut body).unwrap());
    let e = vector_embedding();
    let shard = e.encoded_len().next_multiple_of(2);
    message::encode(&e, &mut body[len..len + shard]).unwrap();
    len += shard;
    body.truncate(len);
    let mut datagram = vec![0u8; 256];
    let n = write_datagram(auth, header, &body, &mut datagram).unwrap();
    datagram.truncate(n);
    (body, datagram)
}

/// The embedding of vector 4: 128 x 24 f16, tensor byte i = i mod 123 (every value finite).
fn defaults_embedding() -> Embedding {
    Embedding::new(
        0,
        1_000_000,
        ModelId::new("oyu1brtpe18").unwrap(),
        Dtype::F16,
        128,
        24,
        Vec::new(),
        (0..128 * 24 * 2).map(|i| (i % 123) as u8).collect(),
    )
    .unwrap()
}

/// The datagrams of the first embedding message a lone endpoint at the defaults (sealed
/// under the vector key, tdma, one parity fragment, 1400 bytes) sends, node id 42 and boot
/// epoch 0x0123456789abcdef, with a new embedding every camera period from time 0.
fn defaults_datagrams() -> Vec<Vec<u8>> {
    let config = EndpointConfig::default();
    let period_us = 1_000_000 / u64::from(config.camera_rate_hz);
    let mut tx = endpoint_with(
        42,
        0x0123_4567_89ab_cdef,
        Auth::SwarmKey(vector_key()),
        config,
    );
    let mut buf = vec![0u8; 1400];
    let mut fragments = Vec::new();
    for t in 0..2_000_000u64 {
        let now = Instant::from_micros(t);
        if t % period_us == 0 {
            tx.publish(now, defaults_embedding()).expect("publish");
        }
        if tx.poll_timeout().is_some_and(|d| d <= now) {
            tx.handle_timeout(now);
        }
        while let Some(n) = tx.poll_transmit(now, &mut buf) {
            if Header::parse(&buf[..n]).unwrap().kind == Kind::EmbeddingFragment {
                fragments.push(buf[..n].to_vec());
            }
        }
        if fragments.len() == 6 {
            return fragments;
        }
    }
    panic!("a lone tdma endpoint sends within 2 s");
}

/// The body of a sealed datagram, opened with the vector key.
fn opened(datagram: &[u8]) -> Vec<u8> {
    use chacha20poly1305::{AeadInOut, KeyInit, Tag, XChaCha20Poly1305};
    let cipher = XChaCha20Poly1305::new(&(*vector_key().as_bytes()).into());
    let mut nonce = [0u8; 24];
    nonce[..20].copy_from_slice(&datagram[8..28]);
    let (covered, tag) = datagram.split_at(datagram.len() - 16);
    let mut body = covered[HEADER_LEN..].to_vec();
    let tag = Tag::try_from(tag).unwrap();
    cipher
        .decrypt_inout_detached(
            &nonce.into(),
            &covered[..HEADER_LEN],
            body.as_mut_slice().into(),
            &tag,
        )
        .unwrap();
    body
}

/// The original shards of vector 5: k = 3 shards of 40 bytes, bytes 0..120.
fn rate_vector_originals() -> Vec<Vec<u8>> {
    (0..3u8).map(|j| (40 * j..40 * (j + 1)).collect()).collect()
}

/// Recovery shards from one rate of the crate alone.
fn encode_with_rate(originals: &[Vec<u8>], m: usize, high: bool) -> Vec<Vec<u8>> {
    fn run<E: RateEncoder<DefaultEngine>>(mut e: E, originals: &[Vec<u8>]) -> Vec<Vec<u8>> {
        for o in originals {
            e.add_original_shard(o).unwrap();
        }
        let result = e.encode().unwrap();
        result.recovery_iter().map(<[u8]>::to_vec).collect()
    }
    let (k, len, engine) = (originals.len(), originals[0].len(), DefaultEngine::new());
    if high {
        run(
            HighRateEncoder::new(k, m, len, engine, None).unwrap(),
            originals,
        )
    } else {
        run(
            LowRateEncoder::new(k, m, len, engine, None).unwrap(),
            originals,
        )
    }
}

fn render_defaults() -> String {
    let d = defaults_datagrams();
    let body = opened(&d[0]);
    let block_len = usize::from(body[1]);
    let e = defaults_embedding();
    let mut head = vec![0u8; e.encoded_len()];
    message::encode(&e, &mut head).unwrap();
    let digests: Vec<u8> = d.iter().flat_map(|x| Sha256::digest(x).to_vec()).collect();
    let lengths: Vec<String> = d.iter().map(|x| x.len().to_string()).collect();
    format!(
        "```text\n\
         Vector 4: the defaults: tdma, m = 1, 1400 bytes, sealed; k = 5, shard 1236 bytes\n\
         message    {}\n\
         schedule   {}\n\
         parity     {}\n\
         datagram0  {}\n\
         sha256     {}\n\
         lengths    {}\n\
         ```\n",
        hex(&head[..31]),
        hex(&body[..block_len]),
        hex(&opened(&d[5])),
        hex(&d[0]),
        hex(&digests),
        lengths.join(" "),
    )
}

fn render_rates() -> String {
    let originals = rate_vector_originals();
    let recovery = reed_solomon_simd::encode(3, 5, &originals).unwrap();
    let lines: Vec<String> = originals
        .iter()
        .enumerate()
        .map(|(j, o)| format!("original{j}  {}\n", hex(o)))
        .chain(
            recovery
                .iter()
                .enumerate()
                .map(|(j, r)| format!("recovery{j}  {}\n", hex(r))),
        )
        .collect();
    format!(
        "```text\n\
         Vector 5: Reed-Solomon parity, k = 3, m = 5, 40-byte shards (low rate)\n\
         {}```\n",
        lines.concat()
    )
}

fn render() -> String {
    let key = vector_key();
    let sealed_header = vector_header(true, true);
    let (body, sealed) = build(
        &Auth::SwarmKey(key.clone()),
        &sealed_header,
        Some(&vector_schedule()),
    );
    let mut nonce = sealed[8..28].to_vec();
    nonce.extend_from_slice(&[0; 4]);
    let plain_header = vector_header(false, false);
    let (plain_body, plain) = build(&Auth::Insecure, &plain_header, None);
    let crc = &plain[plain.len() - 4..];
    let originals: Vec<Vec<u8>> = (0..2u8).map(|j| (64 * j..64 * (j + 1)).collect()).collect();
    let recovery = reed_solomon_simd::encode(2, 2, &originals).unwrap();
    format!(
        "```text\n\
         Vector 1: sealed fragment with a schedule block\n\
         key        {}\n\
         header     {}\n\
         nonce      {}\n\
         plaintext  {}\n\
         datagram   {}\n\
         ```\n\n\
         ```text\n\
         Vector 2: unauthenticated fragment (insecure mode)\n\
         header     {}\n\
         body       {}\n\
         crc32      {}\n\
         datagram   {}\n\
         ```\n\n\
         ```text\n\
         Vector 3: Reed-Solomon parity, k = 2, m = 2, 64-byte shards\n\
         original0  {}\n\
         original1  {}\n\
         recovery0  {}\n\
         recovery1  {}\n\
         ```\n\n\
         {}\n\
         {}",
        hex(key.as_bytes()),
        hex(&sealed[..HEADER_LEN]),
        hex(&nonce),
        hex(&body),
        hex(&sealed),
        hex(&plain[..HEADER_LEN]),
        hex(&plain_body),
        hex(crc),
        hex(&plain),
        hex(&originals[0]),
        hex(&originals[1]),
        hex(&recovery[0]),
        hex(&recovery[1]),
        render_defaults(),
        render_rates(),
    )
}

fn document() -> String {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/protocol.md");
    std::fs::read_to_string(path).expect("docs/protocol.md is readable")
}

fn documented_vectors(doc: &str) -> &str {
    let begin = doc.find("<!-- vectors:begin -->\n").expect("begin marker") + 23;
    let end = doc.find("<!-- vectors:end -->").expect("end marker");
    &doc[begin..end]
}

/// The hex of field `name` of vector `n` in the document, continuation lines included.
fn field(doc: &str, n: usize, name: &str) -> Vec<u8> {
    let block = doc
        .split("```text\n")
        .find(|b| b.starts_with(&format!("Vector {n}:")))
        .expect("vector block");
    let mut hex = String::new();
    let mut inside = false;
    for line in block.lines() {
        if let Some(rest) = line.strip_prefix(&format!("{name} ")) {
            inside = true;
            hex.push_str(rest.trim());
        } else if inside && line.starts_with("           ") {
            hex.push_str(line.trim());
        } else {
            inside = false;
        }
    }
    (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).unwrap())
        .collect()
}

#[test]
fn documented_vectors_are_what_the_code_writes() {
    let doc = document();
    let expected = render();
    assert!(
        documented_vectors(&doc) == expected,
        "docs/protocol.md vectors differ from the code; they should read:\n{expected}"
    );
}

#[test]
fn documented_datagrams_are_accepted_and_decoded() {
    let doc = document();
    let key = SwarmKey::from_bytes(field(&doc, 1, "key").try_into().unwrap());
    for (n, auth) in [(1, Auth::SwarmKey(key)), (2, Auth::Insecure)] {
        let mut rx = endpoint_with(9, 9, auth, naive());
        rx.handle_datagram(at(0), &field(&doc, n, "datagram"));
        let got = received(&mut rx);
        assert_eq!(got.len(), 1, "vector {n}: {:?}", rx.stats().drops);
        assert_eq!(got[0].embedding, vector_embedding());
        assert_eq!(got[0].sequence, 3);
        if n == 1 {
            assert_eq!(rx.peers(Instant::ZERO)[0].schedule, Some(vector_schedule()));
        }
        assert!(events(&mut rx)
            .iter()
            .all(|e| !matches!(e, Event::PeerLost { .. })));
    }
}

#[test]
fn documented_defaults_vector_is_what_the_endpoint_sends() {
    let doc = document();
    let sent = defaults_datagrams();
    assert_eq!(sent.len(), 6);
    assert_eq!(field(&doc, 4, "datagram0"), sent[0]);
    assert_eq!(field(&doc, 4, "parity"), opened(&sent[5]));
    let digests = field(&doc, 4, "sha256");
    for (i, d) in sent.iter().enumerate() {
        assert_eq!(
            &digests[32 * i..32 * (i + 1)],
            &Sha256::digest(d)[..],
            "{i}"
        );
    }
    // The documented first datagram with the other five: a receiver at the defaults
    // delivers the embedding and exposes the schedule block.
    let mut rx = endpoint_with(
        9,
        9,
        Auth::SwarmKey(vector_key()),
        EndpointConfig::default(),
    );
    rx.handle_datagram(at(0), &field(&doc, 4, "datagram0"));
    deliver(&mut rx, at(0), &sent[1..]);
    assert_eq!(
        rx.stats().drops.get(covis_protocol::DropReason::Redundant),
        1
    );
    assert_eq!(
        rx.stats().drops.total(),
        1,
        "only the trailing parity is redundant"
    );
    let got = received(&mut rx);
    assert_eq!(got.len(), 1);
    assert_eq!(got[0].embedding, defaults_embedding());
    let mut block = ScheduleBlock::default();
    ScheduleBlock::parse_into(&field(&doc, 4, "schedule"), &mut block).unwrap();
    assert_eq!(rx.peers(Instant::ZERO)[0].schedule, Some(block));
    // Lose any one data fragment: the documented parity restores it.
    for lost in 0..5 {
        let mut rx = endpoint_with(
            9,
            9,
            Auth::SwarmKey(vector_key()),
            EndpointConfig::default(),
        );
        for (_, d) in sent.iter().enumerate().filter(|&(i, _)| i != lost) {
            rx.handle_datagram(at(0), d);
        }
        assert_eq!(received(&mut rx)[0].embedding, defaults_embedding());
        assert_eq!(rx.stats().embeddings_recovered, 1);
    }
}

#[test]
fn the_vectors_tell_the_two_reed_solomon_rates_apart() {
    let doc = document();
    let originals = rate_vector_originals();
    let recovery: Vec<Vec<u8>> = (0..5)
        .map(|j| field(&doc, 5, &format!("recovery{j}")))
        .collect();
    assert_eq!(field(&doc, 5, "original0"), originals[0]);
    assert_eq!(
        recovery,
        encode_with_rate(&originals, 5, false),
        "k = 3, m = 5: low rate"
    );
    assert_ne!(recovery, encode_with_rate(&originals, 5, true));
    // From any three documented shards the crate's decoder restores the originals.
    let restored = reed_solomon_simd::decode(
        3,
        5,
        [(1, &originals[1])],
        recovery.iter().enumerate().skip(3),
    )
    .unwrap();
    assert_eq!(restored[&0], originals[0]);
    assert_eq!(restored[&2], originals[2]);
    // Vector 4's parity (k = 5, m = 1) is the high rate's.
    let sent = defaults_datagrams();
    let data = opened_data_shards(&sent);
    let parity = field(&doc, 4, "parity");
    assert_eq!(vec![parity.clone()], encode_with_rate(&data, 1, true));
    assert_ne!(vec![parity], encode_with_rate(&data, 1, false));
}

/// The five data shards of vector 4, the schedule block cut off the first.
fn opened_data_shards(sent: &[Vec<u8>]) -> Vec<Vec<u8>> {
    sent[..5]
        .iter()
        .map(|d| {
            let body = opened(d);
            let has_schedule = d[4] & 2 != 0;
            let skip = if has_schedule {
                usize::from(body[1])
            } else {
                0
            };
            body[skip..].to_vec()
        })
        .collect()
}
