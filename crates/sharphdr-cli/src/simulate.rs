//! `sharphdr simulate`.
use crate::Failure;

#[derive(clap::Args, Debug)]
pub struct Args {}

pub fn run(_args: Args) -> Result<(), Failure> {
    Err(crate::usage("simulate is not implemented yet"))
}
