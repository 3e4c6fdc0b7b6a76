//! The axum server and its page (being written).
