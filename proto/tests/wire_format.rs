//! Golden bytes: the exact encoding of one fixed message of every type.
//!
//! A failure here means the wire format changed. Do not just paste the new
//! bytes: bump `SCHEMA_VERSION` (so that old and new services refuse each
//! other with a clear message instead of misreading), note the bump in its
//! doc comment, and then update the bytes.

mod samples;

use isfm_proto::{decode, encode, Message};
use std::fmt::Debug;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn check<T: Message + PartialEq + Debug>(msg: T, seq: u64, golden: &str) {
    let bytes = encode(seq, &msg).expect("encodes");
    assert_eq!(
        hex(&bytes),
        golden,
        "wire bytes of {} changed (see the note at the top of this file)",
        T::KIND
    );
    let back = decode::<T>(&bytes).expect("decodes");
    assert_eq!(back.payload, msg);
    assert_eq!(back.header.seq, seq);
    assert_eq!(back.header.stamp_ns, msg.stamp_ns());
}

#[test]
fn imu_sample() {
    check(
        samples::imu(),
        1,
        concat!(
            "020101fd002c292935fff526fd002c292935fff526fca9f1d24d6260bfec51b8",
            "1e85eb913fd7a3703d0ad7b33fcdcccccccc2c2240e78c28ed0dbec03fe9b7af",
            "03e78c0dc0",
        ),
    );
}

#[test]
fn camera_image() {
    check(
        samples::image(),
        2,
        "020202fbd007fbd0070103020006000102fdfeff",
    );
}

#[test]
fn feature_frame() {
    check(
        samples::features(),
        3,
        concat!(
            "020303fc00e1f505fc00e1f5050002070000000000f476400000000000106f40",
            "0000000000000000fca9f1d24d62503ffb2c0100000000000024400000000000",
            "607d40000000000000e8bf000000000000e03f",
        ),
    );
}

#[test]
fn state_estimate() {
    check(
        samples::state(),
        4,
        concat!(
            "020404fc2a9ab70efc2a9ab70e000000000000e03f000000000000d0bf000000",
            "0000000040000000000000e03f000000000000e03f000000000000e0bf000000",
            "000000e03f000000000000f03f00000000000000400000000000000840000000",
            "000000c03f0000000000000000000000000000c0bf0000000000000000000000",
            "000000e03f0000000000000000000000000000000000000000000000001f85eb",
            "51b89e23c0fca9f1d24d62503ffca9f1d24d62603ffa7e6abc7493683f7b14ae",
            "47e17a843f7b14ae47e17a943fb81e85eb51b89e3f0100000000000000000000",
            "000000000000000000000000000000000000000000f03f000000000000000000",
            "0000000000000000000000000000009a9999999999893ffca9f1d24d62503f02",
            "04000000000000f03f000000000000e03f000000000000e03f00000000000000",
            "402a12",
        ),
    );
}

#[test]
fn calibration_estimate() {
    check(
        samples::calibration(),
        5,
        concat!(
            "020505fc00286beefc00286bee010001fbf002fbe0010000000000a87c400000",
            "000000947c400000000000f076400000000000006f4001000000000000d0bf00",
            "0000000000b03f00000000000000000000000000000000000000000000e03f00",
            "0000000000d0bf0000000000000040000000000000e03f000000000000e03f00",
            "0000000000e0bf000000000000e03ffca9f1d24d62503ffca9f1d24d62603ffa",
            "7e6abc7493683f7b14ae47e17a843f7b14ae47e17a943fb81e85eb51b89e3f9a",
            "9999999999b93f9a9999999999c9bf9a999999999923c07b14ae47e17a843f7b",
            "14ae47e17a843ffca9f1d24d62503f9a9999999999893ffca9f1d24d62503f08",
        ),
    );
}

#[test]
fn ground_truth() {
    check(
        samples::groundtruth(),
        6,
        concat!(
            "0206060a0a000000000000e03f000000000000d0bf0000000000000040000000",
            "000000e03f000000000000e03f000000000000e0bf000000000000e03f000000",
            "0000000000000000000000064000000000000000000000000000000000000000",
            "0000000000000000000000d03f00000000000000000000000000000000000000",
            "0000000000000000000000000000000000000000000000000000000000000000",
            "000000000000000000000000001f85eb51b89e23c0",
        ),
    );
}

#[test]
fn health() {
    check(
        samples::health(),
        7,
        concat!(
            "0207079a9a09657374696d61746f72fbdc05fbe803fbde0301046c6174650301",
            "116d616c666f726d65645f7061796c6f6164070772756e6e696e67",
        ),
    );
}

#[test]
fn metrics() {
    check(
        samples::metrics(),
        8,
        concat!(
            "020808121264019a9999999999a93f01000000000000e03f0001cdcccccccccc",
            "0840013333333333330740019a9999999999b93f01fca9f1d24d62703f00",
        ),
    );
}

#[test]
fn points() {
    check(
        samples::points(),
        9,
        concat!(
            "02090914140101fb2c01000000000000f83f00000000000000c0000000000000",
            "d03f000000000000c03f",
        ),
    );
}
