# World model request: advance one dream session by one action.
string session
CarAction action
