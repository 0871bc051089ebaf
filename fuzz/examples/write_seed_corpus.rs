//! Writes the committed seed corpus: `cargo run --example write_seed_corpus -- corpus`.
//! Seeds are real traffic (sealed and insecure datagrams of a 6 KiB embedding, with and
//! without parity, a restart, a replay) so mutation starts from deep inside the protocol.

use covis_contract::air::Envelope;
use covis_fuzz::{frame, fuzz_config, fuzz_key};
use covis_protocol::{
    Dtype, Embedding, Endpoint, Identity, Instant, ModelId, NodeId, SchedulerKind,
};

fn traffic(epoch: u64, messages: u64) -> Vec<Vec<u8>> {
    let identity = Identity {
        node_id: NodeId(5),
        boot_epoch: epoch,
        auth: fuzz_key(),
    };
    let mut ep = Endpoint::new(fuzz_config(), identity, 0, Instant::ZERO).unwrap();
    let mut buf = vec![0u8; 1400];
    let mut out = Vec::new();
    for m in 0..messages {
        let e = Embedding::new(
            1,
            m,
            ModelId::new("oyu1brtpe18").unwrap(),
            Dtype::F16,
            128,
            24,
            Vec::new(),
            vec![(m % 0x3c) as u8; 128 * 24 * 2],
        )
        .unwrap();
        ep.publish(Instant::ZERO, e).unwrap();
        while let Some(n) = ep.poll_transmit(Instant::ZERO, &mut buf) {
            out.push(buf[..n].to_vec());
        }
    }
    out
}

fn main() -> std::io::Result<()> {
    let root = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or("corpus".into()));
    let write = |target: &str, name: &str, bytes: &[u8]| -> std::io::Result<()> {
        let dir = root.join(target);
        std::fs::create_dir_all(&dir)?;
        std::fs::write(dir.join(name), bytes)
    };
    let first = traffic(1, 2);
    let restarted = traffic(2, 1);
    write("endpoint", "two-embeddings", &frame(&first))?;
    let mut mixed = first.clone();
    mixed.extend(restarted.iter().cloned());
    mixed.extend(first.iter().cloned()); // replay of the old epoch
    write("endpoint", "restart-and-replay", &frame(&mixed))?;
    write("header", "fragment", &first[0])?;
    write("header", "tail-fragment", &first[5])?;
    // Records for crafted_fragments: node, seq, index, k, n, shard/2, time step, fill; a
    // fill with the top bit set adds a schedule block. The first byte picks the scheduler.
    let records: Vec<u8> = (0..6u8)
        .flat_map(|i| [1, 3, i, 5, 6, 40, 1, i])
        .chain([2, 1, 0, 1, 1, 30, 0, 9])
        .chain([3, 2, 4, 0, 2, 3, 5, 0x85]) // a beacon
        .chain([1, 4, 0, 1, 1, 20, 3, 0x81]) // a fragment with a schedule block
        .collect();
    for (index, scheduler) in SchedulerKind::ALL.iter().enumerate() {
        let mut seed = vec![index as u8];
        seed.extend_from_slice(&records);
        write(
            "reassembly",
            &format!("parity-and-schedules-{scheduler}"),
            &seed,
        )?;
    }
    // Records for air: length, sender, time step, envelope. Two nodes register, one moves,
    // one sends a real embedding's datagrams, someone asks for the counters.
    let mut envelopes = vec![
        (1, 0, Envelope::Hello { node: 1 }.encode()),
        (2, 0, Envelope::Hello { node: 2 }.encode()),
        (
            3,
            1,
            Envelope::Position {
                node: 2,
                x: 3.0,
                y: -1.5,
            }
            .encode(),
        ),
    ];
    for d in &first[..6] {
        let data = Envelope::Data {
            node: 1,
            datagram: d,
        };
        envelopes.push((1, 20, data.encode()));
    }
    envelopes.push((4, 200, Envelope::Stats.encode()));
    let mut air = Vec::new();
    for (sender, step, bytes) in envelopes {
        air.extend_from_slice(&(bytes.len() as u16).to_be_bytes());
        air.extend_from_slice(&[sender, step]);
        air.extend_from_slice(&bytes);
    }
    write("air", "two-nodes-one-embedding", &air)?;
    // Local API frames: a status request, then a publish with a small tensor.
    let mut frames = Vec::new();
    for (header, payload) in [
        (&br#"{"op":"status"}"#[..], &[][..]),
        (
            &br#"{"op":"publish","model_id":"m","dtype":"u8","rows":1,"features":2,"quantization":[[1.0,0.0],[0.5,1e5]]}"#[..],
            &[7u8, 9][..],
        ),
    ] {
        frames.extend_from_slice(&(header.len() as u32).to_be_bytes());
        frames.extend_from_slice(&(payload.len() as u32).to_be_bytes());
        frames.extend_from_slice(header);
        frames.extend_from_slice(payload);
    }
    write("frame", "status-and-publish", &frames)?;
    Ok(())
}
