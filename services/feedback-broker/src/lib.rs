//! The feedback broker: queries from dataset D, every labelling protocol of the paper in a browser page, answers durable in SQLite, labels out
