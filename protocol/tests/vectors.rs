//! The test vectors in `docs/protocol.md` are what this code writes and reads.
//!
//! The vectors are rendered here from their inputs and must appear verbatim between the
//! `<!-- vectors:begin -->` and `<!-- vectors:end -->` markers of the document; then each
//! datagram from the document is fed to an endpoint, which must deliver the embedding.

mod common;

use common::*;
use covis_protocol::auth::write_datagram;
use covis_protocol::wire::{Header, Kind, ReceptionReport, ScheduleBlock, HEADER_LEN};
use covis_protocol::{message, Auth, Dtype, Embedding, Event, ModelId, Quantization, SwarmKey};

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
        next_slot: 3,
        cycle_slots: 8,
        rate_centihertz: 1500,
        reports: vec![ReceptionReport {
            node_id: 7,
            heard: 250,
            flags: 0,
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
         ```\n",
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
            assert_eq!(rx.peers()[0].schedule, Some(vector_schedule()));
        }
        assert!(events(&mut rx)
            .iter()
            .all(|e| !matches!(e, Event::PeerLost { .. })));
    }
}
