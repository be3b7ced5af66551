//! `tf.train.Example` (tensorflow/core/example/{example,feature}.proto) as hand-derived prost messages:
//! no .proto files, no protoc, no build script. The messages have been stable for years.
//!
//! prost accepts packed and unpacked repeated scalars alike, keeps the last value of a duplicated map
//! key (protobuf merge rules), and, decoding from `Bytes`, hands out `bytes_list` values as zero-copy
//! slices of the record buffer (JPEG frames are never copied before the shard writer).

use std::collections::BTreeMap;

use bytes::Bytes;
use prost::Message;

use crate::error::DecodeError;

#[derive(Clone, PartialEq, Message)]
pub struct Example {
    #[prost(message, optional, tag = "1")]
    pub features: Option<Features>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Features {
    /// `map<string, Feature>`; a BTreeMap so iteration (and encoding) order is deterministic.
    #[prost(btree_map = "string, message", tag = "1")]
    pub feature: BTreeMap<String, Feature>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Feature {
    #[prost(oneof = "Kind", tags = "1, 2, 3")]
    pub kind: Option<Kind>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
pub enum Kind {
    #[prost(message, tag = "1")]
    BytesList(BytesList),
    #[prost(message, tag = "2")]
    FloatList(FloatList),
    #[prost(message, tag = "3")]
    Int64List(Int64List),
}

#[derive(Clone, PartialEq, Message)]
pub struct BytesList {
    #[prost(bytes = "bytes", repeated, tag = "1")]
    pub value: Vec<Bytes>,
}

#[derive(Clone, PartialEq, Message)]
pub struct FloatList {
    #[prost(float, repeated, tag = "1")]
    pub value: Vec<f32>,
}

#[derive(Clone, PartialEq, Message)]
pub struct Int64List {
    /// Plain varints (not zigzag): a negative value is a 10-byte varint.
    #[prost(int64, repeated, tag = "1")]
    pub value: Vec<i64>,
}

impl Example {
    /// Decodes one record payload (zero-copy for bytes values).
    pub fn parse(data: Bytes) -> Result<Self, DecodeError> {
        Example::decode(data).map_err(|e| DecodeError(format!("not a tf.train.Example: {e}")))
    }

    /// Serializes (keys in sorted order, lists packed, as TFDS writes them).
    pub fn to_bytes(&self) -> Vec<u8> {
        self.encode_to_vec()
    }

    /// The feature map (empty when the message has no `features`).
    pub fn into_map(self) -> BTreeMap<String, Feature> {
        self.features.map(|f| f.feature).unwrap_or_default()
    }

    /// Builds an Example from `(key, feature)` pairs (later duplicates replace earlier ones).
    pub fn from_features(items: impl IntoIterator<Item = (String, Feature)>) -> Self {
        Example { features: Some(Features { feature: items.into_iter().collect() }) }
    }
}

impl Feature {
    pub fn floats(v: Vec<f32>) -> Self {
        Feature { kind: Some(Kind::FloatList(FloatList { value: v })) }
    }
    pub fn ints(v: Vec<i64>) -> Self {
        Feature { kind: Some(Kind::Int64List(Int64List { value: v })) }
    }
    pub fn bytes(v: Vec<Bytes>) -> Self {
        Feature { kind: Some(Kind::BytesList(BytesList { value: v })) }
    }

    /// Wire type name for messages (`bytes_list`, `float_list`, `int64_list`, `empty`).
    pub fn kind_name(&self) -> &'static str {
        match &self.kind {
            Some(Kind::BytesList(_)) => "bytes_list",
            Some(Kind::FloatList(_)) => "float_list",
            Some(Kind::Int64List(_)) => "int64_list",
            None => "empty",
        }
    }

    /// Number of values.
    pub fn len(&self) -> usize {
        match &self.kind {
            Some(Kind::BytesList(l)) => l.value.len(),
            Some(Kind::FloatList(l)) => l.value.len(),
            Some(Kind::Int64List(l)) => l.value.len(),
            None => 0,
        }
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Varint encoder for building hand-made wire bytes below.
    fn varint(mut v: u64, out: &mut Vec<u8>) {
        while v >= 0x80 {
            out.push((v as u8) | 0x80);
            v >>= 7;
        }
        out.push(v as u8);
    }
    fn len_delim(tag: u8, body: &[u8], out: &mut Vec<u8>) {
        out.push(tag);
        varint(body.len() as u64, out);
        out.extend_from_slice(body);
    }
    /// Example{features{feature{key: value}}} with `value_body` the encoded Feature message.
    fn example_with(entries: &[(&str, Vec<u8>)]) -> Vec<u8> {
        let mut features = Vec::new();
        for (k, v) in entries {
            let mut entry = Vec::new();
            len_delim(0x0A, k.as_bytes(), &mut entry);
            len_delim(0x12, v, &mut entry);
            len_delim(0x0A, &entry, &mut features);
        }
        let mut ex = Vec::new();
        len_delim(0x0A, &features, &mut ex);
        ex
    }

    #[test]
    fn packed_and_unpacked_lists_decode_alike() {
        // float_list packed: 0x12 { 0x0A len f32... }; unpacked: 0x12 { 0x0D f32, 0x0D f32 }.
        let floats = [1.5f32, -2.0];
        let mut packed_body = Vec::new();
        for f in floats {
            packed_body.extend_from_slice(&f.to_le_bytes());
        }
        let mut fl_packed = Vec::new();
        len_delim(0x0A, &packed_body, &mut fl_packed);
        let mut fl_unpacked = Vec::new();
        for f in floats {
            fl_unpacked.push(0x0D);
            fl_unpacked.extend_from_slice(&f.to_le_bytes());
        }
        // int64_list with a negative value (10-byte varint, not zigzag), packed and unpacked.
        let ints = [3i64, -1];
        let mut il_packed_body = Vec::new();
        for i in ints {
            varint(i as u64, &mut il_packed_body);
        }
        let mut il_packed = Vec::new();
        len_delim(0x0A, &il_packed_body, &mut il_packed);
        let mut il_unpacked = Vec::new();
        for i in ints {
            il_unpacked.push(0x08);
            varint(i as u64, &mut il_unpacked);
        }
        let wrap = |tag: u8, body: &[u8]| {
            let mut f = Vec::new();
            len_delim(tag, body, &mut f);
            f
        };
        let bytes = example_with(&[
            ("z/packed_f", wrap(0x12, &fl_packed)),
            ("a/unpacked_f", wrap(0x12, &fl_unpacked)),
            ("m/packed_i", wrap(0x1A, &il_packed)),
            ("b/unpacked_i", wrap(0x1A, &il_unpacked)),
        ]);
        let map = Example::parse(Bytes::from(bytes)).unwrap().into_map();
        for k in ["z/packed_f", "a/unpacked_f"] {
            assert_eq!(map[k], Feature::floats(floats.to_vec()), "{k}");
        }
        for k in ["m/packed_i", "b/unpacked_i"] {
            assert_eq!(map[k], Feature::ints(ints.to_vec()), "{k}");
        }
    }

    #[test]
    fn last_duplicate_key_wins_and_bytes_are_zero_copy() {
        let mut bl = Vec::new();
        len_delim(0x0A, b"old", &mut bl);
        let mut f1 = Vec::new();
        len_delim(0x0A, &bl, &mut f1);
        let mut bl2 = Vec::new();
        len_delim(0x0A, b"new-jpeg", &mut bl2);
        let mut f2 = Vec::new();
        len_delim(0x0A, &bl2, &mut f2);
        let buf = Bytes::from(example_with(&[("k", f1), ("k", f2)]));
        let map = Example::parse(buf.clone()).unwrap().into_map();
        let Some(Kind::BytesList(l)) = &map["k"].kind else { panic!("wrong kind") };
        assert_eq!(l.value, vec![Bytes::from_static(b"new-jpeg")]);
        // The value points into the record buffer.
        let range = buf.as_ptr() as usize..buf.as_ptr() as usize + buf.len();
        assert!(range.contains(&(l.value[0].as_ptr() as usize)));
    }

    #[test]
    fn encode_decode_round_trip() {
        let ex = Example::from_features([
            ("steps/action".to_string(), Feature::floats(vec![0.25; 14])),
            ("steps/is_first".to_string(), Feature::ints(vec![1, 0])),
            ("steps/img".to_string(), Feature::bytes(vec![Bytes::from_static(b"\xFF\xD8\xFF"); 2])),
        ]);
        let back = Example::parse(Bytes::from(ex.encode_to_vec())).unwrap();
        assert_eq!(back, ex);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        let e = Example::parse(Bytes::from_static(b"\x0A\xFF\xFF\xFF\xFF\x0F")).unwrap_err();
        assert!(e.0.starts_with("not a tf.train.Example"), "{}", e.0);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(1024))]
        /// Arbitrary bytes, including huge claimed lengths, decode or fail without panicking.
        #[test]
        fn decoder_never_panics(data in proptest::collection::vec(any::<u8>(), 0..256)) {
            let _ = Example::parse(Bytes::from(data));
        }
    }
}
