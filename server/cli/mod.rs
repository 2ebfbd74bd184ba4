//! Subcommand implementations: read files, call the library, print results.

pub mod calibrate;
pub mod export;
pub mod keys;
pub mod report;
pub mod serve;
pub mod service;
pub mod sim;
