//! Any bytes offered as a `ImuSample` payload: decoded or refused, never a
//! panic, an abort or an allocation the bytes cannot back.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(m) = isfm_proto::decode::<isfm_proto::ImuSample>(data) {
        // What decodes must encode again to what the decoder accepts.
        let again = isfm_proto::encode(m.header.seq, &m.payload).expect("re-encode");
        isfm_proto::decode::<isfm_proto::ImuSample>(&again).expect("re-decode");
    }
});
