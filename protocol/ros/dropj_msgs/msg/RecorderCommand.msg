# A command to a recorder, sent as a query to <recorder base>/control; answered with RecorderState.
uint8 STATUS=0
uint8 START=1
uint8 STOP=2
uint8 SPLIT=3
# one of the constants above
uint8 command
# optional label for the file started by START or SPLIT (lower-case letters, digits, _ and -)
string label
