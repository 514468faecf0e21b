//! Any bytes as a record: the raw message stream and the one-pass stream
//! over it (every option on) never panic, end with a completion, and yield
//! nothing after it.

#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use nonaped_schemas::{RecordReader, RecordStream, StreamOptions};

fuzz_target!(|data: &[u8]| {
    let name = Path::new("fuzz.mcap");
    if let Ok(mut reader) = RecordReader::from_bytes(name, data.to_vec()) {
        loop {
            match reader.next_message() {
                Ok(Some(message)) => {
                    let _ = (message.topic(), message.contract_topic());
                }
                Ok(None) => {
                    assert!(reader.completion().is_some());
                    break;
                }
                Err(_) => {
                    // Stays ended.
                    assert!(matches!(reader.next_message(), Ok(None)));
                    break;
                }
            }
        }
    }
    let Ok(reader) = RecordReader::from_bytes(name, data.to_vec()) else {
        return;
    };
    let options = StreamOptions::ALL.with_images();
    if let Ok(mut stream) = RecordStream::from_reader(name, reader, options) {
        for event in stream.by_ref() {
            drop(event);
        }
        assert!(stream.end().is_some());
        assert!(stream.next().is_none());
    }
});
