//! The synthetic labeller: answers the feedback broker's queries as a person would, from the decoded clip frames only
