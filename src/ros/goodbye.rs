//! The participant's goodbye at shutdown: an SPDP dispose of our participant, sent by us.
//!
//! RustDDS 0.15.1 queues that dispose when the participant drops, but its event loop
//! returns on `Stop` before it serves pending writers (`src/rtps/dp_event_loop.rs:409`,
//! ahead of `handle_writer_action` at `:422`), so the message never reaches the wire.
//! Fast DDS (Jazzy's default RMW) then keeps every endpoint of the node, service servers
//! included, until the participant's lease runs out, although the SEDP disposes of the
//! endpoints were sent. A participant dispose makes every peer drop the participant and
//! all its endpoints at once (RTPS 2.3, 8.5.3.2), whatever it made of the SEDP messages.
//!
//! The message is the one the RTPS spec prescribes (9.6.3.9, DATA(p[UD])): a DATA
//! submessage from the SPDP writer to the SPDP reader whose inline QoS carries the
//! participant's key hash and a status info of disposed and unregistered, with the key
//! (the participant GUID) as payload. It goes where SPDP announcements go: the domain's
//! SPDP multicast group (not under `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`) and the
//! well-known SPDP unicast ports of the loopback's first participants, as RustDDS's own
//! localhost probing does. Sending it is best effort: a goodbye that cannot be sent
//! leaves the peers to the lease, as before.

use crate::ros::context::{DdsEnv, DiscoveryRange};
use std::net::{Ipv4Addr, SocketAddrV4, UdpSocket};

/// Loopback participant slots the goodbye is sent to (RustDDS probes 12; Fast DDS and
/// Cyclone DDS hand out slots from 0 upwards on one host).
pub const LOOPBACK_SLOTS: u16 = 32;

/// The SPDP multicast group of every domain (RTPS 2.3, 9.6.1.4.1).
const SPDP_MULTICAST: Ipv4Addr = Ipv4Addr::new(239, 255, 0, 1);

/// RustDDS's vendor id: the goodbye speaks for the RustDDS participant.
const VENDOR_ATOSTEK: [u8; 2] = [0x01, 0x12];

/// The entity id of a participant (the last 4 bytes of its GUID).
const ENTITYID_PARTICIPANT: [u8; 4] = [0x00, 0x00, 0x01, 0xc1];
const ENTITYID_SPDP_READER: [u8; 4] = [0x00, 0x01, 0x00, 0xc7];
const ENTITYID_SPDP_WRITER: [u8; 4] = [0x00, 0x01, 0x00, 0xc2];

const SUBMESSAGE_INFO_TS: u8 = 0x09;
const SUBMESSAGE_DATA: u8 = 0x15;
/// Submessage flags: little endian, inline QoS present, serialized key present.
const FLAG_LITTLE_ENDIAN: u8 = 0x01;
const FLAG_INLINE_QOS: u8 = 0x02;
const FLAG_KEY: u8 = 0x08;

const PID_SENTINEL: u16 = 0x0001;
const PID_PARTICIPANT_GUID: u16 = 0x0050;
const PID_KEY_HASH: u16 = 0x0070;
const PID_STATUS_INFO: u16 = 0x0071;
/// Status info flags: disposed (1) and unregistered (2).
const STATUS_DISPOSED_UNREGISTERED: [u8; 4] = [0, 0, 0, 0x03];
/// Parameter-list CDR, little endian.
const ENCAPSULATION_PL_CDR_LE: [u8; 4] = [0x00, 0x03, 0x00, 0x00];

/// A sequence number past any announcement RustDDS's SPDP writer made (it counts one
/// every few seconds): readers drop samples older than the newest they hold.
const GOODBYE_SEQUENCE: u64 = 1 << 40;

/// The RTPS message that disposes and unregisters the participant `prefix`, stamped
/// `unix_time` (seconds, fraction of 2^-32 s).
pub fn participant_dispose(prefix: [u8; 12], unix_time: (u32, u32)) -> Vec<u8> {
    let mut guid = prefix.to_vec();
    guid.extend_from_slice(&ENTITYID_PARTICIPANT);
    let mut m = Vec::with_capacity(128);
    m.extend_from_slice(b"RTPS");
    m.extend_from_slice(&[2, 3]);
    m.extend_from_slice(&VENDOR_ATOSTEK);
    m.extend_from_slice(&prefix);

    let mut ts = Vec::with_capacity(8);
    ts.extend_from_slice(&unix_time.0.to_le_bytes());
    ts.extend_from_slice(&unix_time.1.to_le_bytes());
    submessage(&mut m, SUBMESSAGE_INFO_TS, FLAG_LITTLE_ENDIAN, &ts);

    let mut data = Vec::with_capacity(96);
    data.extend_from_slice(&0u16.to_le_bytes()); // extra flags
    data.extend_from_slice(&16u16.to_le_bytes()); // octets from here to the inline QoS
    data.extend_from_slice(&ENTITYID_SPDP_READER);
    data.extend_from_slice(&ENTITYID_SPDP_WRITER);
    data.extend_from_slice(&((GOODBYE_SEQUENCE >> 32) as u32).to_le_bytes());
    data.extend_from_slice(&(GOODBYE_SEQUENCE as u32).to_le_bytes());
    parameter(&mut data, PID_KEY_HASH, &guid);
    parameter(&mut data, PID_STATUS_INFO, &STATUS_DISPOSED_UNREGISTERED);
    parameter(&mut data, PID_SENTINEL, &[]);
    data.extend_from_slice(&ENCAPSULATION_PL_CDR_LE);
    parameter(&mut data, PID_PARTICIPANT_GUID, &guid);
    parameter(&mut data, PID_SENTINEL, &[]);
    submessage(&mut m, SUBMESSAGE_DATA, FLAG_LITTLE_ENDIAN | FLAG_INLINE_QOS | FLAG_KEY, &data);
    m
}

fn submessage(m: &mut Vec<u8>, id: u8, flags: u8, body: &[u8]) {
    m.push(id);
    m.push(flags);
    m.extend_from_slice(&(body.len() as u16).to_le_bytes());
    m.extend_from_slice(body);
}

/// A parameter of a parameter list (values here are multiples of 4 bytes already).
fn parameter(m: &mut Vec<u8>, pid: u16, value: &[u8]) {
    m.extend_from_slice(&pid.to_le_bytes());
    m.extend_from_slice(&(value.len() as u16).to_le_bytes());
    m.extend_from_slice(value);
}

/// Where the goodbye goes for `domain_id` under `range`.
pub fn destinations(domain_id: u16, range: DiscoveryRange) -> Vec<SocketAddrV4> {
    let base = 7400 + 250 * domain_id;
    let mut out: Vec<SocketAddrV4> =
        (0..LOOPBACK_SLOTS).map(|slot| SocketAddrV4::new(Ipv4Addr::LOCALHOST, base + 10 + 2 * slot)).collect();
    if range == DiscoveryRange::Subnet {
        out.push(SocketAddrV4::new(SPDP_MULTICAST, base));
    }
    out
}

/// Stops the participant of `context` (the last handle to it: drop every endpoint and
/// node first, so that their SEDP disposes go out) and then says its goodbye, once it
/// no longer announces itself.
pub fn leave(context: ros2_client::Context, env: &DdsEnv) {
    let mut prefix = [0u8; 12];
    prefix.copy_from_slice(rustdds::RTPSEntity::guid(&context.domain_participant()).prefix.as_ref());
    drop(context);
    match send(prefix, env.domain_id, env.range) {
        Ok(n) => tracing::debug!("participant goodbye sent to {n} destinations"),
        Err(e) => tracing::warn!("the participant goodbye could not be sent ({e}); peers keep our endpoints until our lease ends"),
    }
}

/// Sends the goodbye of participant `prefix`; returns how many datagrams went out.
pub fn send(prefix: [u8; 12], domain_id: u16, range: DiscoveryRange) -> std::io::Result<usize> {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    let fraction = ((now.subsec_nanos() as u64) << 32) / 1_000_000_000;
    let message = participant_dispose(prefix, (now.as_secs() as u32, fraction as u32));
    let bind = if range == DiscoveryRange::Localhost { Ipv4Addr::LOCALHOST } else { Ipv4Addr::UNSPECIFIED };
    let socket = UdpSocket::bind(SocketAddrV4::new(bind, 0))?;
    let mut sent = 0;
    for to in destinations(domain_id, range) {
        // A slot nobody listens on, or a host without a multicast route, is no error.
        if socket.send_to(&message, to).is_ok() {
            sent += 1;
        }
    }
    Ok(sent)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_goodbye_is_a_well_formed_rtps_dispose_of_the_participant() {
        let prefix = [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12];
        let m = participant_dispose(prefix, (7, 9));
        assert_eq!(&m[..8], b"RTPS\x02\x03\x01\x12");
        assert_eq!(&m[8..20], &prefix);
        // Submessages chain by their lengths to the end of the message.
        let mut at = 20;
        let mut kinds = Vec::new();
        while at < m.len() {
            let len = u16::from_le_bytes([m[at + 2], m[at + 3]]) as usize;
            kinds.push((m[at], m[at + 1]));
            if m[at] == SUBMESSAGE_DATA {
                let body = &m[at + 4..at + 4 + len];
                assert_eq!(&body[4..8], &ENTITYID_SPDP_READER);
                assert_eq!(&body[8..12], &ENTITYID_SPDP_WRITER);
                // Inline QoS: key hash = the participant GUID, status disposed|unregistered.
                assert_eq!(&body[20..24], &[0x70, 0x00, 16, 0]);
                assert_eq!(&body[24..36], &prefix);
                assert_eq!(&body[36..40], &ENTITYID_PARTICIPANT);
                assert_eq!(&body[40..48], &[0x71, 0x00, 4, 0, 0, 0, 0, 3]);
                assert_eq!(&body[48..52], &[1, 0, 0, 0]);
                assert_eq!(&body[52..56], &ENCAPSULATION_PL_CDR_LE);
                assert_eq!(&body[56..60], &[0x50, 0x00, 16, 0]);
                assert_eq!(&body[60..72], &prefix);
                assert_eq!(&body[76..], &[1, 0, 0, 0]);
            }
            at += 4 + len;
        }
        assert_eq!(at, m.len());
        assert_eq!(kinds, vec![(SUBMESSAGE_INFO_TS, 0x01), (SUBMESSAGE_DATA, 0x0b)]);
    }

    #[test]
    fn localhost_keeps_the_goodbye_on_the_loopback() {
        let local = destinations(3, DiscoveryRange::Localhost);
        assert!(local.iter().all(|a| a.ip().is_loopback()));
        assert_eq!(local[0].port(), 7400 + 750 + 10);
        let subnet = destinations(0, DiscoveryRange::Subnet);
        assert!(subnet.contains(&SocketAddrV4::new(SPDP_MULTICAST, 7400)));
    }
}
