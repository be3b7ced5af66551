// The tch link fix lives in one place: pretrain/build.rs.
include!("pretrain/build.rs");
