//! The Debevec-Malik least-squares system.
