//! Malformed input: random, truncated, corrupted and mislabelled bytes must
//! return an error with a cause, and never panic or allocate without bound.

mod samples;

use isfm_proto::*;
use proptest::prelude::*;

/// Decodes `bytes` as every message type; none may panic.
fn decode_as_everything(bytes: &[u8]) -> usize {
    [
        decode::<ImuSample>(bytes).is_ok(),
        decode::<CameraImage>(bytes).is_ok(),
        decode::<FeatureFrame>(bytes).is_ok(),
        decode::<StateEstimate>(bytes).is_ok(),
        decode::<CalibrationEstimate>(bytes).is_ok(),
        decode::<GroundTruth>(bytes).is_ok(),
        decode::<Health>(bytes).is_ok(),
        decode::<Metrics>(bytes).is_ok(),
        decode::<MapPoints>(bytes).is_ok(),
    ]
    .iter()
    .filter(|ok| **ok)
    .count()
}

fn every_sample() -> Vec<Vec<u8>> {
    vec![
        encode(1, &samples::imu()).unwrap(),
        encode(1, &samples::image()).unwrap(),
        encode(1, &samples::features()).unwrap(),
        encode(1, &samples::state()).unwrap(),
        encode(1, &samples::calibration()).unwrap(),
        encode(1, &samples::groundtruth()).unwrap(),
        encode(1, &samples::health()).unwrap(),
        encode(1, &samples::metrics()).unwrap(),
        encode(1, &samples::points()).unwrap(),
    ]
}

#[test]
fn every_truncation_is_an_error() {
    for bytes in every_sample() {
        assert_eq!(decode_as_everything(&bytes), 1, "exactly one type fits");
        for cut in 0..bytes.len() {
            assert_eq!(
                decode_as_everything(&bytes[..cut]),
                0,
                "a {cut}-byte prefix of a {}-byte message decoded",
                bytes.len()
            );
        }
    }
}

#[test]
fn a_trailing_byte_is_refused() {
    let mut bytes = encode(3, &samples::imu()).unwrap();
    bytes.push(0);
    let err = decode::<ImuSample>(&bytes).unwrap_err();
    assert_eq!(
        err,
        DecodeError::TrailingBytes {
            kind: MessageKind::Imu,
            extra: 1
        }
    );
    assert_eq!(err.cause(), "trailing_bytes");
}

#[test]
fn the_wrong_type_is_refused_by_kind() {
    let bytes = encode(3, &samples::imu()).unwrap();
    let err = decode::<FeatureFrame>(&bytes).unwrap_err();
    assert_eq!(
        err,
        DecodeError::WrongKind {
            found: MessageKind::Imu as u16,
            expected: MessageKind::Features
        }
    );
}

#[test]
fn another_schema_version_is_refused_with_a_readable_message() {
    let mut bytes = encode(3, &samples::imu()).unwrap();
    // The version is the first varint; 2 still fits in one byte.
    bytes[0] = SCHEMA_VERSION as u8 + 1;
    let err = decode::<ImuSample>(&bytes).unwrap_err();
    assert_eq!(err.cause(), "schema_version");
    assert!(err.to_string().contains("upgrade"), "{err}");
}

#[test]
fn oversized_input_is_refused_before_decoding() {
    let bytes = vec![0u8; MAX_MESSAGE_BYTES + 1];
    assert_eq!(
        decode::<CameraImage>(&bytes).unwrap_err().cause(),
        "too_large"
    );
}

#[test]
fn a_huge_length_prefix_does_not_allocate() {
    // A feature frame whose vector length claims 2^62 elements: bincode's
    // limit must refuse it rather than try to reserve the memory.
    let mut bytes = encode(0, &samples::features()).unwrap();
    let (_, header_len) = decode_header(&bytes).unwrap();
    // payload = stamp (varint), camera (u8), then the length varint.
    let good = encode(
        0,
        &FeatureFrame {
            features: vec![],
            ..samples::features()
        },
    )
    .unwrap();
    let len_at = good.len() - 1;
    assert!(len_at > header_len);
    bytes.truncate(len_at);
    bytes.push(0xfd); // u64 marker
    bytes.extend_from_slice(&(1u64 << 62).to_le_bytes());
    let err = decode::<FeatureFrame>(&bytes).unwrap_err();
    assert_eq!(err.cause(), "malformed_payload");
}

#[test]
fn images_over_the_limit_are_refused_on_encode() {
    let img = CameraImage {
        data: vec![0; MAX_MESSAGE_BYTES],
        ..samples::image()
    };
    assert!(matches!(encode(0, &img), Err(EncodeError::TooLarge { .. })));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..512)) {
        decode_as_everything(&bytes);
    }

    #[test]
    fn corrupted_bytes_never_panic(which in 0usize..8, flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6)) {
        let mut bytes = every_sample().swap_remove(which);
        for (at, x) in flips {
            let n = bytes.len();
            bytes[at % n] ^= x;
        }
        decode_as_everything(&bytes);
    }
}
